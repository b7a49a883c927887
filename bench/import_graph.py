"""The package's import graph and its circles (issue 32, item 1's measurement).

    python bench/import_graph.py [--package fishdrake] [--edges] [--layers]

Walks every module of the package with ``ast`` (no import is executed), collects each
``import`` and ``from ... import`` that names a module of the package, at module level or
inside a function or class body, and prints:

- every circle: each strongly connected component of more than one module (a set of modules
  each of which reaches every other through imports), with the imports inside it, each as
  ``importer -> imported  (line N, module level | in function f)``;
- the number of circles and of elementary cycles among them (capped by ``--max-cycles``);
- with ``--layers``, every import that goes up the layers of docs/architecture.md (``LAYERS``).

How a name resolves (the choices, documented here because the language leaves them open):

- ``from fishdrake.x import y`` is an edge to ``fishdrake.x.y`` when that is a module of the
  package, else to ``fishdrake.x`` (``y`` is a name defined there); relative imports resolve
  against the importing module's package.
- Running a submodule also runs its parent packages' ``__init__``; that implicit edge is not
  counted (it would make every package with imports in its ``__init__`` a circle of its own).
  An explicit import of a name from a package's ``__init__`` is counted.
- ``if TYPE_CHECKING:`` blocks are counted like any other import (a circle hidden there is
  still a circle for a reader).

Exit status 0 always: this is a measurement. ``circles(import_edges(root))`` is the API a
test can hold to "no circle".
"""

import argparse
import ast
import pathlib
import sys
from collections import defaultdict

REPO = pathlib.Path(__file__).resolve().parents[1]

# The layers of docs/architecture.md, bottom (0) to top (5). An import may stay in its layer
# or go down; one that goes up is listed by ``--layers``. A module's layer is its own entry,
# else its package's (``fishdrake.study`` covers ``fishdrake.study.solve``).
LAYERS = {
    0: ("physics and schema", [
        "fishdrake", "fishdrake.waves", "fishdrake.species", "fishdrake.kinematics", "fishdrake.linkopt",
        "fishdrake.tail_design", "fishdrake.tail_model", "fishdrake.servo", "fishdrake.drives", "fishdrake.hydrodynamics",
        "fishdrake.loads_kernel", "fishdrake.planar_dynamics", "fishdrake.swim_dynamics", "fishdrake.sensors",
        "fishdrake.scenario", "fishdrake.scenarios", "fishdrake.schema_check", "fishdrake.plausibility",
        "fishdrake.calibration_table", "fishdrake.ports", "fishdrake.atomic_io", "fishdrake.provenance",
        "fishdrake.report", "fishdrake.hardware", "fishdrake.hardware.protocol", "fishdrake.hardware.control_table",
        "fishdrake.hardware.device", "fishdrake.hardware.loadcell", "fishdrake.hardware.laser",
        "fishdrake.hardware.portlock", "fishdrake.hardware.shutdown", "fishdrake.hardware.rig",
        "fishdrake.hardware.emulator", "fishdrake.hardware.dry_run"]),
    1: ("systems", ["fishdrake.controllers", "fishdrake.forces", "fishdrake.step_history", "fishdrake.trajectory_source",
                    "fishdrake.hardware.interface"]),
    2: ("station", ["fishdrake.station"]),
    3: ("simulate", ["fishdrake.simulate", "fishdrake.steady_state", "fishdrake.energy", "fishdrake.prediction_band",
                     "fishdrake.plotting", "fishdrake.analysis", "fishdrake.hardware.run", "fishdrake.hardware.run_log",
                     "fishdrake.hardware.calibrate"]),
    4: ("studies and sweeps", ["fishdrake.calibration", "fishdrake.sweep", "fishdrake.executor", "fishdrake.study"]),
    5: ("commands", ["fishdrake.cli", "fishdrake.commands", "fishdrake.hardware.cli"]),
}


def module_names(package_dir):
    """{dotted module name: file path} for every ``.py`` file under ``package_dir``."""
    package_dir = pathlib.Path(package_dir)
    root = package_dir.name
    names = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = path.relative_to(package_dir).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join((root, *parts))] = path
    return names


class _ImportVisitor(ast.NodeVisitor):
    """Collects (imported dotted name, line, where) with ``where`` the enclosing function or
    "module level"."""

    def __init__(self, module, is_package):
        self.module = module
        self.package = module if is_package else module.rpartition(".")[0]
        self.scope = []
        self.found = []

    def _where(self):
        return f"in function {'.'.join(self.scope)}" if self.scope else "module level"

    def visit_FunctionDef(self, node):
        self.scope.append(node.name)
        self.generic_visit(node)
        self.scope.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_Import(self, node):
        for alias in node.names:
            self.found.append((alias.name, None, node.lineno, self._where()))

    def visit_ImportFrom(self, node):
        if node.level:
            base = self.package.split(".")
            base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
            source = ".".join([*base, node.module] if node.module else base)
        else:
            source = node.module
        for alias in node.names:
            self.found.append((source, alias.name, node.lineno, self._where()))


def import_edges(package_dir):
    """[(importer, imported, line, where)] for every import statement that names a module of the
    package (one row per statement and module, however many names it takes from it)."""
    modules = module_names(package_dir)
    edges = []
    for module, path in modules.items():
        visitor = _ImportVisitor(module, path.name == "__init__.py")
        visitor.visit(ast.parse(path.read_text(), filename=str(path)))
        for source, name, line, where in visitor.found:
            if name is not None and f"{source}.{name}" in modules:
                target = f"{source}.{name}"
            else:
                # ``import a.b.c`` runs a.b.c; a name from a module: that module.
                target = source
                while target and target not in modules:
                    target = target.rpartition(".")[0]
            edge = (module, target, line, where)
            if target and target != module and target in modules and edge not in edges:
                edges.append(edge)  # one edge per import statement and module imported
    return edges


def _strongly_connected(nodes, successors):
    """Tarjan's strongly connected components, iterative (no recursion limit)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []
    counter = 0
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(successors[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = counter
                counter += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(successors[child])))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return components


def circles(edges):
    """The import circles: each strongly connected component of more than one module, as
    a sorted list of module names; the list sorted by size (largest first)."""
    successors = defaultdict(set)
    nodes = set()
    for importer, imported, *_ in edges:
        successors[importer].add(imported)
        nodes.update((importer, imported))
    found = [c for c in _strongly_connected(sorted(nodes), successors) if len(c) > 1]
    return sorted(found, key=lambda c: (-len(c), c))


def elementary_cycles(component, edges, limit=1000):
    """The elementary cycles inside one circle (each as a list of modules, starting at its
    smallest name), at most ``limit`` of them."""
    members = set(component)
    successors = defaultdict(set)
    for importer, imported, *_ in edges:
        if importer in members and imported in members:
            successors[importer].add(imported)
    cycles = []
    order = sorted(members)
    for i, start in enumerate(order):
        allowed = set(order[i:])  # each cycle once: from its smallest member
        path, stack = [start], [iter(sorted(successors[start] & allowed))]
        while stack and len(cycles) < limit:
            child = next(stack[-1], None)
            if child is None:
                stack.pop()
                path.pop()
            elif child == start:
                cycles.append(list(path))
            elif child not in path:
                path.append(child)
                stack.append(iter(sorted(successors[child] & allowed)))
    return cycles


def layer_of(module):
    """The layer number of ``module`` (its own entry in ``LAYERS``, else its package's), or None."""
    entries = {name: number for number, (_, names) in LAYERS.items() for name in names}
    while module:
        if module in entries:
            return entries[module]
        module = module.rpartition(".")[0]
    return None


def upward_imports(edges):
    """The imports that go up the layers: [(importer, imported, line, where)]."""
    return [edge for edge in edges
            if layer_of(edge[0]) is not None and layer_of(edge[1]) is not None
            and layer_of(edge[1]) > layer_of(edge[0])]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--package", default=str(REPO / "fishdrake"), help="the package folder (default: fishdrake/)")
    parser.add_argument("--edges", action="store_true", help="also print every import edge of the package")
    parser.add_argument("--layers", action="store_true",
                        help="also print the imports that go up the layers of docs/architecture.md")
    parser.add_argument("--max-cycles", type=int, default=1000, help="cap on elementary cycles listed per circle")
    args = parser.parse_args(argv)
    edges = import_edges(args.package)
    modules = module_names(args.package)
    inside = sum(1 for *_, where in edges if where != "module level")
    print(f"{len(modules)} modules, {len(edges)} imports of the package's own modules "
          f"({inside} inside functions)")
    if args.edges:
        for importer, imported, line, where in sorted(edges):
            print(f"  {importer} -> {imported}  (line {line}, {where})")
    found = circles(edges)
    total_cycles = 0
    for number, component in enumerate(found, 1):
        members = set(component)
        cycles = elementary_cycles(component, edges, args.max_cycles)
        total_cycles += len(cycles)
        print(f"\ncircle {number}: {len(component)} modules, {len(cycles)} elementary cycles")
        print("  " + ", ".join(component))
        for importer, imported, line, where in sorted(edges):
            if importer in members and imported in members:
                print(f"  {importer} -> {imported}  (line {line}, {where})")
        for cycle in cycles[:20]:
            print("  cycle: " + " -> ".join([*cycle, cycle[0]]))
        if len(cycles) > 20:
            print(f"  ... and {len(cycles) - 20} more")
    if args.layers:
        unplaced = sorted(m for m in modules if layer_of(m) is None)
        if unplaced:
            print(f"\nmodules in no layer: {', '.join(unplaced)}")
        up = upward_imports(edges)
        print(f"\n{len(up)} imports go up the layers:")
        for importer, imported, line, where in sorted(up):
            print(f"  {importer} ({LAYERS[layer_of(importer)][0]}) -> {imported} ({LAYERS[layer_of(imported)][0]})"
                  f"  (line {line}, {where})")
    print(f"\n{len(found)} import circles ({total_cycles} elementary cycles) in {args.package}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
