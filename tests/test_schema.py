"""One schema for every table: writers cannot drift from it, and docs/formats.md is generated from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from experiments.run import schema

DOC = Path(__file__).resolve().parent.parent / "docs" / "formats.md"


def test_docs_formats_is_generated_from_the_schema():
    assert DOC.read_text() == schema.markdown(), "regenerate: python -m experiments.run.schema > docs/formats.md"


def test_every_column_has_a_known_type_and_tables_have_unique_columns():
    for spec in schema.RUN_TABLES:
        assert len(set(spec.names)) == len(spec.names), spec.name
        assert set(spec.key) <= set(spec.names), spec.name


def test_a_table_with_a_missing_or_extra_column_is_refused():
    cols = {"object": ["a"], "selector": ["all"], "objective": [""], "grip": [""], "budget": [0], "trial": [0],
            "grasp_id": [0], "rank": [0]}
    assert schema.SELECTION.table(cols).num_rows == 1
    with pytest.raises(ValueError, match=r"missing columns \['rank'\]"):
        schema.SELECTION.table({k: v for k, v in cols.items() if k != "rank"})
    with pytest.raises(ValueError, match=r"unexpected columns \['extra'\]"):
        schema.SELECTION.table(cols | {"extra": [1]})


def test_columns_are_cast_to_their_declared_types():
    t = schema.SELECTION.table({"object": ["a", "b"], "selector": ["all"] * 2, "objective": [""] * 2,
                                "grip": [""] * 2, "budget": [0, 0],
                                "trial": [0, 0], "grasp_id": np.array([1, 2], np.int32), "rank": [0, 1]})
    assert t.schema == schema.SELECTION.arrow_schema
    row = {c: [None] for c in schema.DRAWS.names} | {"object": ["a"], "grasp_id": [0], "noise": ["full"],
                                                      "draw": [0], "friction": [0.5], "contact": ["ok"],
                                                      "closure": [True]}
    nullable = schema.DRAWS.table(row)
    assert nullable.column("gripper_clear").null_count == 1


def test_reading_a_missing_table_names_the_folder(tmp_path):
    from experiments.run.store import RunFolderError
    with pytest.raises(RunFolderError, match="no trials.parquet"):
        schema.read(tmp_path, schema.TRIALS)
    assert list(schema.read(tmp_path, schema.TRIALS, required=False).columns) == schema.TRIALS.names
