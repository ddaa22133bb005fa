"""The top-level package: its public names, typed call forms and py.typed marker."""

import typing
from pathlib import Path

import pytest

import bclfilter

PUBLIC = ["BCLFilter", "BCLFilterWarning", "BCLNet", "BCLNetConfig", "BCLNetOutput",
          "WeightsError", "estimate_relative_pose", "filter_matches", "find_essential_bcl",
          "find_essential_torch", "intrinsics_from_image_size", "load_model"]


def test_public_names_are_exported():
    assert sorted(bclfilter.__all__) == sorted(PUBLIC)
    for name in PUBLIC:
        assert hasattr(bclfilter, name), name
    assert isinstance(bclfilter.__version__, str)
    assert issubclass(bclfilter.BCLFilterWarning, UserWarning)
    assert issubclass(bclfilter.WeightsError, ValueError)
    assert (Path(bclfilter.__file__).parent / "py.typed").is_file()


@pytest.mark.skipif(not hasattr(typing, "get_overloads"), reason="Python < 3.11")
def test_find_essential_bcl_has_the_four_opencv_call_forms():
    forms = typing.get_overloads(bclfilter.find_essential_bcl)
    names = {tuple(f.__code__.co_varnames[2:4]) for f in forms}
    assert names == {("cameraMatrix", "method"), ("focal", "pp"),
                     ("cameraMatrix1", "distCoeffs1"), ("cameraMatrix1", "cameraMatrix2")}
    assert len(forms) == 8  # each with return_info False / True
