"""A failed ``import xela`` never deletes a folder it did not create (``.git`` inside)."""

from pathlib import Path

import numpy as np

from graspstate.cli import main
from graspstate.data.xela import XELA_COLUMNS


def _episode(folder: Path) -> Path:
    folder.mkdir(parents=True)
    for s in (1, 2):
        np.savetxt(folder / f"xela_sensor{s}.csv", 37400 + np.zeros((40, 48)), delimiter=",",
                   header=",".join(XELA_COLUMNS), comments="", fmt="%.1f")
    (folder / "meta_data.csv").write_text("frequency_hz\n40\n")
    return folder


def test_failed_xela_import_keeps_a_folder_of_dot_files(tmp_path: Path, capsys) -> None:
    ds = tmp_path / "ds"
    (ds / ".git").mkdir(parents=True)
    (ds / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (ds / ".gitattributes").write_text("*.npz filter=lfs\n")
    eps = [_episode(tmp_path / day / "ep1") for day in ("day1", "day2")]  # same trial id
    argv = ["import", "xela", *map(str, eps), "--object", "cup", "--commanded-ramp", "-q"]
    assert main([*argv, "--dataset", str(ds)]) == 2
    assert "appears twice" in capsys.readouterr().err
    assert sorted(p.name for p in ds.iterdir()) == [".git", ".gitattributes"]
    assert (ds / ".git" / "HEAD").read_text() == "ref: refs/heads/main\n"
    # a folder the command created is removed again
    assert main([*argv, "--dataset", str(tmp_path / "new")]) == 2
    assert not (tmp_path / "new").exists()
