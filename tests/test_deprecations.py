"""The old import paths (CHANGELOG.md) still work until kemp 0.4, each with a DeprecationWarning naming where the
name lives now; and the converters' old keyword options still work, with a warning, as a ConversionOptions."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from kemp_data.conversion import ConversionOptions

MOVED = [
    ("kemp_data.pipeline", "convert_womd", "kemp_data.conversion"),
    ("kemp_data.womd", "convert_womd", "kemp_data.conversion"),
    ("kemp_data.av1", "convert_av1", "kemp_data.conversion"),
    ("kemp_data.av2", "convert_av2", "kemp_data.conversion"),
    ("kemp_metrics.score", "score_womd", "kemp_metrics.score.womd"),
    ("kemp_metrics.score", "MissingReport", "kemp_metrics.score.missing"),
    ("kemp_metrics.report", "format_table", "kemp_metrics.score.report"),
    ("kemp_metrics.predictions", "read_predictions", "kemp_metrics.io.womd.predictions"),
    ("kemp_metrics.predictions", "PredictionSet", "kemp_metrics.io.womd.units"),
    ("kemp_metrics.predictions", "match_scenario", "kemp_metrics.score.womd"),
    ("kemp_metrics.submission", "write_submission", "kemp_metrics.io.womd.submission"),
    ("kemp_metrics.submission", "export_womd", "kemp_metrics.score.export"),
    ("kemp_metrics.ground_truth", "load_scenario_tracks", "kemp_metrics.io.womd.ground_truth"),
    ("kemp_metrics.argoverse", "score_argoverse", "kemp_metrics.score.argoverse"),
    ("kemp_metrics.argoverse", "read_argoverse_predictions", "kemp_metrics.io.argoverse.predictions"),
    ("kemp_metrics.argoverse.score", "format_table", "kemp_metrics.score.report"),
    ("kemp_metrics.argoverse.predictions", "write_argoverse_parquet", "kemp_metrics.io.argoverse.predictions"),
    ("kemp_metrics.argoverse.ground_truth", "iter_argoverse_ground_truth", "kemp_metrics.io.argoverse.ground_truth"),
]


@pytest.mark.parametrize(("old", "name", "new"), MOVED, ids=[f"{o}.{n}" for o, n, _ in MOVED])
def test_an_old_path_gives_the_same_object_and_says_where_it_went(old, name, new):
    module = importlib.import_module(old)
    with pytest.warns(DeprecationWarning, match=rf"{old}\.{name} moved to {new}\.{name} \(the old path goes in kemp"):
        found = getattr(module, name)
    assert found is getattr(importlib.import_module(new), name)


def test_an_unknown_name_is_still_an_attribute_error():
    module = importlib.import_module("kemp_metrics.predictions")
    with pytest.raises(AttributeError, match="has no attribute 'nothing_here'"):
        module.nothing_here  # noqa: B018


def test_the_plot_alias_works(tmp_path):
    pytest.importorskip("matplotlib")
    import kemp_metrics.report as report
    from kemp_viz.pr_curves import plot_pr_curves

    with pytest.warns(DeprecationWarning, match="kemp_viz.pr_curves.plot_pr_curves"):
        assert report.plot_pr_curves is plot_pr_curves


def test_an_adapter_alias_loads_no_conversion():
    """Importing the adapters (whose aliases name the conversion) imports neither the conversion nor the shards."""
    code = ("import sys, kemp_data.womd, kemp_data.av1, kemp_data.av2; "
            "print(sorted(m for m in sys.modules if m.startswith(('kemp_data.conversion', 'kemp_data.shards'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_old_keyword_options_of_the_converters(tmp_path, womd_fixture_files):
    from kemp_data.conversion import convert_womd
    from kemp_data.shards.reader import read_manifest

    with pytest.warns(DeprecationWarning, match=r"convert_womd\(fmt=, overwrite=\): pass options=ConversionOptions"):
        old = convert_womd(womd_fixture_files[:1], tmp_path / "old", fmt="arrow", overwrite=True)
    new = convert_womd(womd_fixture_files[:1], tmp_path / "new", options=ConversionOptions(fmt="arrow"))
    assert old.format == new.format == "arrow" and old.samples == new.samples
    old_shards, new_shards = read_manifest(tmp_path / "old")["shards"], read_manifest(tmp_path / "new")["shards"]
    assert [e["crc32c"] for e in old_shards] == [e["crc32c"] for e in new_shards]
    with pytest.raises(TypeError, match="unexpected keyword argument 'nonsense'"):
        convert_womd(womd_fixture_files[:1], tmp_path / "x", nonsense=1)
    with pytest.raises(TypeError, match="both options= and"):
        convert_womd(womd_fixture_files[:1], tmp_path / "x", options=ConversionOptions(), fmt="npz")
