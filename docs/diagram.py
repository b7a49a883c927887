"""Draws the README's picture of the swim diagram from the diagram itself.

    python docs/diagram.py [--scenario-name trevally] [--depth 2] [--out docs/diagram.png]

Builds the shipped scenario's swim diagram as the rig runs it (``MakeSwimDiagram`` with the
station's every output, ``MakeTailStation(outputs="all")``, and ``SwimDynamics`` in the loop
fed by the load cell), takes Drake's own Graphviz description of it
(``Diagram.GetGraphvizString``), leaves out the ``VectorLogSink`` loggers (they only record
signals, and they are half the boxes), and renders it with Graphviz's ``dot``. Also writes
the ``.dot`` text beside the picture. Needs the ``dot`` program (Debian: ``apt-get install
graphviz``; or ``pip install graphviz-pure``, a Rust port of Graphviz, with its
``graphviz-pure`` program on PATH as ``dot``); the PNG in the repository was made with
graphviz-pure 0.2.2 (Graphviz 16.1.0's port) and Drake 1.51.1.
"""

import argparse
import pathlib
import re
import shutil
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent


def without_loggers(dot_text):
    """``dot_text`` with every ``VectorLogSink`` node and the edges into it removed."""
    nodes = re.findall(r"^(s\d+) \[shape=none, border=0, label=<\n(?:(?!>\];\n).)*?<B>VectorLogSink</B>.*?>\];\n",
                       dot_text, flags=re.M | re.S)
    for node in nodes:
        dot_text = re.sub(rf"^{node} \[shape=none.*?>\];\n", "", dot_text, count=1, flags=re.M | re.S)
        dot_text = re.sub(rf"^.*-> {node}:.*\n", "", dot_text, flags=re.M)
    return dot_text


def swim_diagram_dot(scenario_name="trevally", depth=2):
    """Drake's Graphviz text of ``scenario_name``'s swim diagram as the rig runs it, loggers
    left out."""
    from fishdrake.scenario import load_scenario
    from fishdrake.station import MakeSwimDiagram, MakeTailStation

    scenario = load_scenario(scenario_name=scenario_name)
    station, _ = MakeTailStation(scenario, outputs="all")
    swim = MakeSwimDiagram(scenario, station=station, swim_in_loop=True)
    return without_loggers(swim.diagram.GetGraphvizString(max_depth=depth))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario-name", default="trevally", help="a shipped scenario (default trevally)")
    parser.add_argument("--depth", type=int, default=2, help="levels of nested diagrams drawn (default 2)")
    parser.add_argument("--out", default=str(HERE / "diagram.png"), help="the picture (default docs/diagram.png)")
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    if out.suffix.lower() != ".png":
        parser.error(f"--out {args.out!r} must end in .png")
    if shutil.which("dot") is None:
        parser.error("Graphviz's 'dot' program is not on PATH (Debian: apt-get install graphviz)")
    text = swim_diagram_dot(args.scenario_name, args.depth)
    out.with_suffix(".dot").write_text(text)
    subprocess.run(["dot", "-Tpng", "-Gdpi=60", "-o", str(out)], input=text.encode(), check=True)
    print(f"wrote {out} and {out.with_suffix('.dot')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
