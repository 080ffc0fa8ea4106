"""Registration of meteornet's operators (``torch.ops.meteornet.*``).

``torch.library.custom_op`` wraps each kernel in ``torch._disable_dynamo``, which imports
``torch._dynamo`` on the op's first call: 2.5-4 s on a 2-core machine, in every process that
runs one op (each ``meteornet`` command, each worker of a data loader started with spawn). The
ops here are registered with the lower-level ``torch.library.Library`` instead: the same schema
(inferred from the annotations, as ``custom_op`` infers it), one kernel for every device
(``CompositeExplicitAutograd``, as ``custom_op`` registers a kernel given no device type) and a
fake kernel for tracing. ``torch.compile`` and ``torch.export`` see the same operator: Dynamo
puts an operator call in its graph without tracing into its kernel, so the kernel needs no
Dynamo guard. The ops take no gradient (their inputs are detached by the public functions);
``torch.library.opcheck`` checks each (tests/ops/test_custom_ops.py)."""

from __future__ import annotations

from collections.abc import Callable

import torch

_LIB = torch.library.Library("meteornet", "FRAGMENT")  # noqa: TOR901 - the ops' namespace, kept alive here


class Op:
    """A registered operator (``fn`` its kernel; callers use ``torch.ops.meteornet.<name>``):
    :meth:`register_fake` adds its fake kernel."""

    def __init__(self, qualname: str, fn: Callable):
        ns, name = qualname.split("::")
        if ns != "meteornet":
            raise ValueError(f"meteornet's operators live in the meteornet namespace, not {ns!r}")
        self.qualname = qualname
        _LIB.define(name + torch.library.infer_schema(fn, mutates_args=()))
        _LIB.impl(name, fn, "CompositeExplicitAutograd")

    def register_fake(self, fake: Callable) -> Callable:
        torch.library.register_fake(self.qualname, fake, lib=_LIB)
        return fake


def op(qualname: str) -> Callable[[Callable], Op]:
    """Decorator: register ``fn`` as the operator ``qualname`` (``"meteornet::name"``)."""
    return lambda fn: Op(qualname, fn)
