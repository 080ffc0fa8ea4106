"""Backend choice for the ops.

* ``"numba"``: the CPU kernels of :mod:`meteornet.ops._numba_kernels` (uniform grids,
  blocked exact FPS). Fastest measured on CPU at every size MeteorNet meets
  (``benchmarks/bench_ops.py``); compiled once per machine and cached on disk.
* ``"torch"``: pure PyTorch, chunked over queries so memory stays bounded. It runs on
  any device and is the CUDA path (no compile step at install). It computes exactly
  what the naive references compute.
* ``"triton"``: the Triton GPU kernels of :mod:`meteornet.ops._triton_kernels` (FPS,
  ball query, kNN) for CUDA tensors, with the ``[gpu]`` extra; float32 and lower precisions
  (float64 runs the ``"torch"`` path). On CPU tensors only under Triton's interpreter
  (``TRITON_INTERPRET=1``), which the tests use.
* ``"auto"`` (default): ``"numba"`` for CPU tensors, ``"triton"`` for CUDA tensors when
  triton is installed, ``"torch"`` otherwise; the environment variable
  ``METEORNET_OPS_BACKEND`` replaces ``"auto"`` by a backend for every call that does not
  name one (e.g. ``torch`` on a GPU, to compare). Numba was measured faster on CPU at every
  size, down to 32 points (docs/ops.md), so there is no size switch.

Threads: the parallel Numba kernels use as many threads as ``torch.get_num_threads()``
(so ``torch.set_num_threads`` governs both), on Numba's ``tbb`` threading layer (Intel
oneTBB, the ``tbb`` package) where it loads, else on its ``workqueue`` layer; never on
``omp``, the GNU OpenMP pool torch runs, unless the user asks for it with
``NUMBA_THREADING_LAYER``. Why (``benchmarks/bench_contention.py``, 2 cores, 6 busy-loop
processes competing): OpenMP threads busy-wait between parallel regions, and on a machine
whose cores other processes hold a region then waits for descheduled threads: the kernels on
``omp`` ran 10-50x slower than idle (a ball query of 2,048 centres in 16,384 points: 96 ms
instead of 1.9 ms), on ``tbb`` 3.0-5.2x (the peer libraries: 3.3-4.8x), while idle ``tbb``
is as fast as ``omp``. Calls below ``MIN_PARALLEL_WORK``
run serially whatever the layer.

The ``workqueue`` layer admits one caller at a time and no layer's pool survives a fork:
the dispatch therefore runs the serial twin of every kernel in a second Python thread that
calls while another is inside a parallel kernel, in a forked child of a process that has run
one (e.g. ``DataLoader`` workers on Linux), and when torch is set to one thread.
"""

from __future__ import annotations

import contextlib
import os
import threading

import numpy as np
import torch
from torch import Tensor

from ._validate import check_choice

BACKENDS = ("auto", "numba", "torch", "triton")

def load_tbb() -> bool:
    """Make oneTBB's library loadable for Numba's ``tbb`` layer; True if it is.

    The ``tbb`` wheel puts ``libtbb.so.12`` in ``<prefix>/lib``, which is not on the
    loader's path outside conda, so Numba's ``tbbpool`` fails to import and Numba silently
    falls back to another layer. Loading the library first, by its full path and with
    global symbols, lets ``tbbpool`` bind to it."""
    import ctypes
    import importlib
    import importlib.metadata

    try:
        files = importlib.metadata.files("tbb") or []
    except importlib.metadata.PackageNotFoundError:
        files = []
    names = ("libtbb.so.12", "libtbb.12.dylib", "tbb12.dll")
    for f in files:
        if f.name in names:
            path = str(f.locate())
            if os.path.exists(path):
                if os.name == "nt":
                    os.add_dll_directory(os.path.dirname(path))
                try:
                    ctypes.CDLL(path, mode=getattr(ctypes, "RTLD_GLOBAL", 0))
                except OSError:
                    continue
                break
    try:
        importlib.import_module("numba.np.ufunc.tbbpool")
    except ImportError:
        return False
    return True


#: the values of ``NUMBA_THREADING_LAYER`` Numba accepts: a layer by name, or a rule it picks by
#: (``safe``: fork- and thread-safe, i.e. tbb; ``threadsafe``: tbb or omp; ``forksafe``: tbb, or
#: omp where it is not GNU OpenMP, or workqueue; ``default``: Numba's priority order)
NUMBA_LAYERS = ("tbb", "omp", "workqueue", "safe", "forksafe", "threadsafe", "default")
_NEEDS_TBB = ("tbb", "safe")  # no other layer satisfies these
_TBB_FIRST = ("tbb", "safe", "forksafe", "threadsafe", "default")  # rules that pick tbb when it loads


def _layer_from_env() -> str | None:
    raw = os.environ.get("NUMBA_THREADING_LAYER", "").strip()
    if not raw:
        return None
    layer = raw.lower()
    if layer not in NUMBA_LAYERS:
        raise ValueError(f"NUMBA_THREADING_LAYER={raw!r} is not a threading layer Numba knows: use one of "
                         f"{', '.join(NUMBA_LAYERS)}, or unset it (meteornet then runs tbb, else workqueue)")
    return layer


def threading_layer() -> str:
    """The layer (or rule) the kernels' first parallel launch asks Numba for (see module doc):
    a user's ``NUMBA_THREADING_LAYER``, else ``tbb`` where oneTBB loads (the ``tbb`` package,
    installed with meteornet on x86-64), else ``workqueue``.

    Whenever the value lets Numba choose tbb, oneTBB's library is loaded first (Numba cannot
    find the wheel's ``libtbb`` by itself outside conda); a value only tbb satisfies (``tbb``,
    ``safe``) where oneTBB does not load, or a value Numba does not know, is refused here with
    one line, before any kernel runs."""
    layer = _layer_from_env()
    if layer is None:
        return "tbb" if load_tbb() else "workqueue"
    tbb = load_tbb() if layer in _TBB_FIRST else None  # loaded whenever Numba may choose tbb
    if tbb is False and layer in _NEEDS_TBB:
        raise ValueError(f"NUMBA_THREADING_LAYER={layer} needs Intel oneTBB, which does not load here: "
                         "pip install tbb (installed with meteornet on x86-64), or use omp or workqueue, or unset it")
    return layer


def threading_report() -> tuple[str, str]:
    """``(layer in use, why)`` for ``meteornet info``: starts Numba's thread pool on the layer
    :func:`threading_layer` chooses (as the first parallel kernel would) and reads which layer
    Numba loaded."""
    import numba

    layer = threading_layer()
    numba.config.THREADING_LAYER = layer
    why = (f"NUMBA_THREADING_LAYER={layer} in the environment" if _layer_from_env() is not None else
           "meteornet's default: oneTBB loads, from the tbb package" if layer == "tbb" else
           "meteornet's default where oneTBB does not load: pip install tbb for it")
    try:
        numba.get_num_threads()  # launches the pool
        used = numba.threading_layer()
    except ValueError as err:
        return "none", f"{why}: {str(err).splitlines()[0]}"
    return used, why


#: smallest amount of work (queries x candidates, or clouds x points x samples) for which the
#: parallel kernel runs. Chosen from ``bench_contention.py``'s rows on the development machine:
#: calls of 32 queries were as fast or faster serially, idle and loaded; calls of thousands of
#: queries gain from threads on an idle machine.
MIN_PARALLEL_WORK = {"fps": 1 << 20, "ball": 1 << 13, "knn": 1 << 13}


def resolve(backend: str, device: torch.device) -> str:
    check_choice("backend", backend, BACKENDS)
    if backend == "auto" and os.environ.get("METEORNET_OPS_BACKEND", "auto") != "auto":
        backend = check_choice("METEORNET_OPS_BACKEND", os.environ["METEORNET_OPS_BACKEND"], BACKENDS)
    if backend == "auto":
        if device.type == "cpu":
            return "numba"
        return "triton" if device.type == "cuda" and triton_available() else "torch"
    if backend == "numba" and device.type != "cpu":
        raise ValueError(f"backend='numba' runs on CPU tensors only, got tensors on {device}")
    if backend == "triton":
        if not triton_available():
            raise ValueError("backend='triton' needs the triton package: pip install 'meteornet[gpu]'")
        if device.type == "cpu" and os.environ.get("TRITON_INTERPRET") != "1":
            raise ValueError("backend='triton' runs on CUDA tensors, or on CPU tensors under Triton's "
                             "interpreter (TRITON_INTERPRET=1, for tests)")
        if device.type not in ("cpu", "cuda"):
            raise ValueError(f"backend='triton' runs on CUDA tensors, got tensors on {device}")
    return backend


def check_backend(backend: str, device: torch.device) -> None:
    """Refuse a bad ``backend`` before an op is called (eagerly; the op resolves it again
    when it runs, which is where a traced graph checks it)."""
    if not torch.compiler.is_compiling():
        resolve(backend, device)


_TRITON: bool | None = None


def triton_available() -> bool:
    """Whether ``triton`` imports (the ``[gpu]`` extra); checked once."""
    global _TRITON
    if _TRITON is None:
        import importlib.util

        _TRITON = importlib.util.find_spec("triton") is not None
    return _TRITON


_parallel_pid: int | None = None  # the process that started Numba's thread pool


def use_parallel() -> bool:
    """Whether to run the parallel Numba kernels in this process now (see module doc)."""
    global _parallel_pid
    pid = os.getpid()
    if _parallel_pid is not None and _parallel_pid != pid:
        return False  # forked after the pool started: parallel kernels would abort
    want = torch.get_num_threads()
    if want <= 1:
        return False
    import numba

    want = min(want, numba.config.NUMBA_NUM_THREADS)
    if _parallel_pid is None:
        _parallel_pid = pid
    try:
        have = numba.get_num_threads()  # the first call launches the threading layer
    except ValueError as err:  # the layer asked for does not load here (e.g. omp without an OpenMP runtime)
        lines = [ln for ln in str(err).splitlines() if ln.strip() and not ln.startswith("HINT")]
        raise ValueError(f"Numba's threading layer {numba.config.THREADING_LAYER!r} does not load here "
                         f"({'; '.join(lines)}): set NUMBA_THREADING_LAYER to one that does (tbb, workqueue), "
                         "or unset it") from None
    if have != want:
        numba.set_num_threads(want)
    return True


_parallel_lock = threading.Lock()


@contextlib.contextmanager
def parallel_slot(work: int = 1 << 30, min_work: int = 0):
    """Yields whether this call may run a parallel kernel, and keeps torch's thread count.

    Parallel only when it pays and is safe: ``work >= min_work`` (see ``MIN_PARALLEL_WORK``),
    the process may run parallel kernels (:func:`use_parallel`), and no other thread of this
    process is inside one: a second thread runs the serial twin instead of waiting, so two
    threads never start two thread teams on the same cores (and Numba's ``workqueue`` layer,
    the fallback when ``tbb`` does not load, is never entered twice: it aborts the process on
    concurrent use)."""
    with keep_torch_threads():
        par = work >= min_work and use_parallel() and _parallel_lock.acquire(blocking=False)
        try:
            yield par
        finally:
            if par:
                _parallel_lock.release()


@contextlib.contextmanager
def choose_kernel(parallel, serial, work: int, op: str):
    """The one launch rule of the ops: yields ``parallel`` when a call of ``work`` for ``op``
    (a key of ``MIN_PARALLEL_WORK``) may run a parallel kernel (:func:`parallel_slot`), else
    its serial twin ``serial``; torch's thread count is kept either way."""
    with parallel_slot(work, MIN_PARALLEL_WORK[op]) as par:
        yield parallel if par else serial


@contextlib.contextmanager
def keep_torch_threads():
    """Run Numba kernels without changing torch's thread count.

    Numba's OpenMP threading layer and torch share GNU OpenMP: when Numba launches that layer
    (the first call of a kernel loaded from the on-disk cache, even a serial one) it sets
    OpenMP's thread count to ``NUMBA_NUM_THREADS``, which silently changes
    ``torch.get_num_threads()`` (measured: 1 -> 2 on a 2-core machine), so a process that asked
    for one thread went on with two, and its float results depended on whether the kernels
    were compiled in this process or loaded from the cache. Restores the count if it moved."""
    want = torch.get_num_threads()
    try:
        yield
    finally:
        if torch.get_num_threads() != want:
            torch.set_num_threads(want)


def kernel_dtype(dtype: torch.dtype) -> torch.dtype:
    """The precision the CPU kernels compute in: float64 stays, everything else float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def to_numpy(x: Tensor, dtype: torch.dtype | None = None) -> np.ndarray:
    """A C-contiguous NumPy view (a copy only where needed) of a CPU tensor."""
    x = x.detach()
    if dtype is not None and x.dtype != dtype:
        x = x.to(dtype)
    return x.contiguous().numpy()


def query_chunk(batch: int, n: int, width: int = 1, budget: int = 1 << 23) -> int:
    """Queries per chunk so that a dense (batch, chunk, n, width) block stays within
    ``budget`` elements (32 MiB of float32 at the default)."""
    return max(1, budget // max(1, batch * n * width))
