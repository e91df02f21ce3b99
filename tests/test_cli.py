"""The command line: list, run (snapshots, PNG, printed L1 errors), clear errors."""

import json

import pytest

from jaxsph.cli import main


def test_list_shows_scenes_and_parameters(capsys):
    assert main(["list", "-v"]) == 0
    out = capsys.readouterr().out
    for name in ("sod", "rarefaction", "strong-shock"):
        assert name in out
    assert "resolution" in out and "alpha" in out and "= 400" in out


def test_run_writes_snapshots_plot_and_errors(tmp_path, capsys):
    out_dir = tmp_path / "sod"
    code = main(["run", "sod", "--set", "resolution=64", "--set", "smoothing=fixed",
                 "--out", str(out_dir)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "L1 errors" in printed and "0.068" in printed
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == ["errors.json", "initial.hdf5", "snapshot_000.hdf5", "snapshot_001.hdf5",
                     "snapshot_002.hdf5", "sod.png"]
    from jaxsph.io import read_snapshot
    initial_state, _ = read_snapshot(out_dir / "initial.hdf5")
    assert float(initial_state.time) == 0.0
    errors = json.loads((out_dir / "errors.json").read_text())
    assert [row["time"] for row in errors["l1"]] == [0.068, 0.14, 0.2]
    # 64 particles per unit length: coarse, but the profile must be the right one.
    assert errors["l1"][-1]["density"] < 0.05
    # a second run into the same folder is refused: nothing is overwritten silently
    assert main(["run", "sod", "--set", "resolution=64", "--out", str(out_dir)]) == 2
    assert "already holds a run" in capsys.readouterr().err


@pytest.mark.parametrize("argv,message", [
    (["run", "sodd"], "unknown scene 'sodd'; valid scenes: sod, rarefaction, strong-shock"),
    (["run", "sod", "--set", "alhpa=1"], "unknown parameter 'alhpa'"),
    (["run", "sod", "--set", "resolution=ten"], "'resolution' must be int"),
    (["run", "sod", "--set", "alpha"], "--set expects key=value, got 'alpha'"),
])
def test_bad_arguments_are_clear_errors(argv, message, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err
