"""The architecture as DESIGN.md states it, read from the source (tests/import_graph.py)."""

from __future__ import annotations

import import_graph

EDGES = import_graph.graph()


def test_no_import_cycle_counting_imports_inside_functions():
    assert import_graph.cycles(EDGES) == []


def test_the_graph_sees_imports_inside_functions():
    # experiments.cli.runs imports the pipeline only inside its command functions (fast --help).
    assert "experiments.pipeline.chain" in EDGES["experiments.cli.runs"]
    assert import_graph.cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_imports_flow_experiments_sim_planning():
    assert import_graph.layering_violations(EDGES) == []


def test_the_rooms_of_experiments_import_downwards_only():
    assert import_graph.room_violations(EDGES) == []
    assert set(filter(None, map(import_graph.room, EDGES))) == set(import_graph.ROOMS)


def test_no_private_name_is_imported_across_modules():
    assert import_graph.private_imports() == []
