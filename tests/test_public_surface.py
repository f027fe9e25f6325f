"""The top level holds what a user reaches for; rotations live in ``jaxmocap.rotations``."""

from __future__ import annotations

import warnings

import pytest

import jaxmocap as jm
import jaxmocap._rotations as impl
import jaxmocap.rotations as jr


def test_rotations_namespace_is_the_implementation():
    assert len(jr.__all__) >= 25
    for name in jr.__all__:
        assert getattr(jr, name) is getattr(impl, name), name
        assert callable(getattr(jr, name)), name


def test_top_level_lists_no_rotation_helper_and_stays_small():
    assert set(jm.__all__).isdisjoint(jr.__all__)
    assert "rotations" in jm.__all__ and "process" in jm.__all__
    assert len(jm.__all__) <= 40, sorted(jm.__all__)


def test_old_top_level_rotation_names_resolve_with_a_warning_that_says_where():
    with pytest.warns(FutureWarning, match=r"jaxmocap\.rotations\.quat_mul"):
        f = jm.quat_mul
    assert f is jr.quat_mul
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jm.process is not None  # a top-level name: no warning
    with pytest.raises(AttributeError, match="no attribute 'quat_mull'"):
        jm.quat_mull  # noqa: B018
