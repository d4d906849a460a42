"""The shared input checks: output paths refused before any work, model intervals."""

import os

import pytest

from openmm_chain._validate import (
    MODEL_INTERVALS,
    check_model,
    check_output_folder,
    check_output_path,
)


def test_output_path_whose_parent_is_a_file(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(ValueError, match=r"out: expected a path in an existing folder, "
                                         r"found .*\('.*afile' is a file, not a folder\)"):
        check_output_path("out", afile / "t.h5")
    with pytest.raises(ValueError, match=r"is a file, not a folder"):
        check_output_path("out", afile / "deeper" / "t.h5")
    with pytest.raises(ValueError, match=r"folder '.*missing' does not exist"):
        check_output_path("out", tmp_path / "missing" / "t.h5")


def test_output_path_that_is_a_folder(tmp_path):
    folder = tmp_path / "d.h5"
    folder.mkdir()
    for overwrite in (False, True):
        with pytest.raises(ValueError, match=r"out: expected a file path, found the folder"):
            check_output_path("out", folder, overwrite=overwrite)


def test_output_path_suffixes(tmp_path):
    with pytest.raises(ValueError, match=r"plot: expected a file ending in one of .png, "
                                         r".pdf, found '.*p.xyz'"):
        check_output_path("plot", tmp_path / "p.xyz", suffixes=(".png", ".pdf"))
    assert check_output_path("plot", tmp_path / "p.PNG", suffixes=(".png",)).name == "p.PNG"


def test_output_path_unnamed_for_the_parser(tmp_path):
    with pytest.raises(ValueError, match=r"^expected a path in an existing folder"):
        check_output_path(None, tmp_path / "no" / "x")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in a read-only folder")
def test_output_path_in_a_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(ValueError, match="expected a folder that can be written"):
            check_output_path("out", ro / "t.h5")
        with pytest.raises(ValueError, match="expected a folder that can be written"):
            check_output_folder("out", ro / "new")
    finally:
        ro.chmod(0o700)


def test_output_folder(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(ValueError, match=r"expected a folder \(existing or new\), found the "
                                         r"file"):
        check_output_folder("out", afile)
    with pytest.raises(ValueError, match=r"inside the file"):
        check_output_folder("out", afile / "sub")
    assert check_output_folder("out", tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # nothing is created


@pytest.mark.parametrize("name, bad, good", [
    ("dmax", [0.0, 1.0], [0.5]), ("gamma", [0.0, -1.0], [1e-9]),
    ("eps", [-1e-12], [0.0, 2.0]), ("cutoff", [0.0], [0.1]), ("tolerance", [0.0], [1e-6]),
])
def test_model_intervals(name, bad, good):
    assert name in MODEL_INTERVALS
    for v in bad:
        with pytest.raises(ValueError, match=f"{name}: expected a number in"):
            check_model(name, v)
    for v in good:
        assert check_model(name, v) == v
