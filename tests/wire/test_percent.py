"""Percent conversions of the adaptation path, checked against the DBC's own scaling."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.wire.codec import Codec
from gateway.wire.dbc import load_database
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import InterventionState, TorqueFeedback, TorqueLimits
from gateway.wire.percent import (
    PCT_BIT,
    REFERENCE_FLOOR_NM,
    nm_to_report_pct,
    pct_to_nm,
    quantise_reference_nm,
)

CODEC = Codec()


def test_pct_bit_is_the_dbc_scale() -> None:
    """One bit of the torque-percent signals is the DBC's scale of ActualTorquePct."""
    msg = load_database().get_message_by_name("GW_TorqueFeedback")
    assert msg.get_signal_by_name("ActualTorquePct").scale == PCT_BIT


def test_pct_to_nm() -> None:
    """50 % of 260 Nm is 130 Nm."""
    assert pct_to_nm(50.0, 260.0) == 130.0


def test_report_pct_is_on_the_grid_and_clipped() -> None:
    """Reported percentages are whole bits and never beyond +-100 %."""
    assert nm_to_report_pct(100.0, 260.0) / PCT_BIT == round(nm_to_report_pct(100.0, 260.0)
                                                              / PCT_BIT)
    assert nm_to_report_pct(400.0, 260.0) == 100.0
    assert nm_to_report_pct(-400.0, 260.0) == -100.0


def test_report_pct_of_non_finite_torque_is_zero() -> None:
    """A NaN torque reports 0 % rather than a value the codec would refuse."""
    assert nm_to_report_pct(math.nan, 260.0) == 0.0


def test_reference_is_quantised_and_floored() -> None:
    """The reference goes on the 0.5 Nm grid, never below the floor nor above 1000 Nm."""
    assert quantise_reference_nm(233.74) == 233.5
    assert quantise_reference_nm(0.0) == REFERENCE_FLOOR_NM
    assert quantise_reference_nm(5000.0) == 1000.0
    assert quantise_reference_nm(math.nan) == REFERENCE_FLOOR_NM


@given(ref=st.floats(min_value=0.0, max_value=1200.0),
       share=st.floats(min_value=-1.0, max_value=1.0))
def test_reported_percent_round_trips_within_one_bit(ref: float, share: float) -> None:
    """Torque -> % -> CAN frame -> % -> torque comes back within one bit of the reference."""
    reference = quantise_reference_nm(ref)
    torque = share * reference
    fb = TorqueFeedback(asr_ack=True, msr_ack=False,
                        intervention_state=InterventionState.REDUCTION,
                        actual_torque_pct=nm_to_report_pct(torque, reference),
                        driver_demand_pct=0.0)
    lim = TorqueLimits(nm_to_report_pct(torque, reference), 0.0, reference)
    back = CODEC.decode(CODEC.encode(fb))
    back_lim = CODEC.decode(CODEC.encode(lim))
    assert isinstance(back, Decoded)
    assert isinstance(back.frame, TorqueFeedback)
    assert isinstance(back_lim, Decoded)
    assert isinstance(back_lim.frame, TorqueLimits)
    pct = back.frame.actual_torque_pct
    assert pct is not None
    ref_back = back_lim.frame.reference_torque_nm
    assert ref_back == reference
    assert pct_to_nm(pct, ref_back) == pytest.approx(torque, abs=PCT_BIT / 100 * reference)
