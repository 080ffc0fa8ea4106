"""The package's imports form layers with no circle: every ``import`` / ``from ... import`` of
a meteornet module inside ``src/meteornet`` (module-level and inside functions alike, read from
the source, not by importing it) goes to a module of the same or a lower layer, and no set of
modules imports itself round. docs/layout.md draws the same order."""

import ast
from collections import defaultdict
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "meteornet"

#: lowest first; a room (a top-level module or subpackage of meteornet) imports only rooms of its
#: own layer or below. "__init__" is the package itself (it registers the ops).
LAYERS = [
    ("utils",),
    ("ops", "__init__"),
    ("nn",),
    ("models", "metrics"),
    ("data",),
    ("sources",),
    ("config",),
    ("tasks",),
    ("engine",),
    ("stream", "deploy", "show", "reproduce", "bench", "pretrained"),
    ("cli", "__main__"),
]
LAYER = {room: i for i, rooms in enumerate(LAYERS) for room in rooms}

#: the rooms of ``meteornet.data``, lowest first, by the same rule: file formats, then what stands
#: between a dataset and a batch, the data section of a run's configuration, the datasets (real
#: and generated: neither imports the other), and the table of them all
DATA_LAYERS = [
    ("formats",),
    ("pipeline",),
    ("section", "params"),
    ("real", "generated"),
    ("registry", "__init__"),
]
DATA_LAYER = {room: i for i, rooms in enumerate(DATA_LAYERS) for room in rooms}


def _name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> dict[str, set[str]]:
    modules = {_name(p): p for p in SRC.rglob("*.py")}
    edges: dict[str, set[str]] = defaultdict(set)
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                if base.split(".")[0] != "meteornet":
                    continue
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.split(".")[0] == "meteornet"]
            for t in targets:
                while t not in modules and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t in modules and t != name:
                    edges[name].add(t)
    for name in modules:
        edges.setdefault(name, set())
    return edges


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_every_room_has_a_layer():
    rooms = {_room(m) for m in _graph()}
    assert rooms <= set(LAYER), f"rooms without a layer in LAYERS: {sorted(rooms - set(LAYER))}"


def test_no_import_circle():
    assert _circles(_graph()) == []


def test_no_import_from_a_lower_layer_to_a_higher_one():
    climbs = sorted(f"{a} -> {b}" for a, bs in _graph().items() for b in bs
                    if LAYER[_room(a)] < LAYER[_room(b)])
    assert climbs == []


def _data_room(module: str) -> str:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 else "__init__"


def _data_edges() -> list[tuple[str, str]]:
    return [(a, b) for a, bs in _graph().items() for b in bs
            if _room(a) == "data" and _room(b) == "data"]


def test_every_data_room_has_a_layer():
    rooms = {_data_room(m) for m in _graph() if _room(m) == "data"}
    assert rooms == set(DATA_LAYER), f"rooms of meteornet.data without a layer: {sorted(rooms - set(DATA_LAYER))}"


def test_data_rooms_import_only_their_own_layer_or_below():
    climbs = sorted(f"{a} -> {b}" for a, b in _data_edges() if DATA_LAYER[_data_room(a)] < DATA_LAYER[_data_room(b)])
    assert climbs == []


def test_real_and_generated_datasets_do_not_import_each_other():
    across = sorted(f"{a} -> {b}" for a, b in _data_edges()
                    if {_data_room(a), _data_room(b)} == {"real", "generated"})
    assert across == []


def test_the_check_finds_circles_and_climbs():
    """The checks themselves, on a drawing that has both."""
    edges = {"meteornet.data.a": {"meteornet.config"}, "meteornet.config": {"meteornet.data.a"}}
    assert _circles(edges) == [["meteornet.config", "meteornet.data.a"]]
    assert LAYER[_room("meteornet.data.a")] < LAYER[_room("meteornet.config")]  # data -> config climbs


#: modules that may be longer: the Numba kernels are one job (the CPU kernels of the ops)
LONG_ALLOWED = {"ops/_numba_kernels.py"}
MAX_LINES = 350


def test_no_module_is_two_jobs_long():
    """A module above ~350 lines has usually grown a second job: split it (docs/layout.md)."""
    long = {str(p.relative_to(SRC)): n for p in SRC.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES and str(p.relative_to(SRC)) not in LONG_ALLOWED}
    assert not long, f"modules above {MAX_LINES} lines: {long}"
