"""The exception family: one root, one subclass per area, Unreachable with a reason."""

from __future__ import annotations

import pytest

from gonio import errors


def test_every_area_error_is_a_gonio_error():
    for cls in (
        errors.ConfigError,
        errors.ModelError,
        errors.CommError,
        errors.ServoHardwareError,
        errors.CaptureError,
        errors.BudgetError,
        errors.DataError,
        errors.Unreachable,
    ):
        assert issubclass(cls, errors.GonioError)


def test_model_error_is_also_a_value_error():
    assert issubclass(errors.ModelError, ValueError)


@pytest.mark.parametrize("reason", errors.UNREACHABLE_REASONS)
def test_unreachable_carries_its_reason(reason):
    exc = errors.Unreachable(reason, f"pose 3: {reason}")
    assert exc.reason == reason
    assert str(exc) == f"pose 3: {reason}"
    assert str(errors.Unreachable(reason)) == reason


def test_unreachable_rejects_a_reason_outside_the_contract():
    with pytest.raises(ValueError, match="accepted: below-horizon"):
        errors.Unreachable("too-far")
