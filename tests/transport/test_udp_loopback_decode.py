"""udp_loopback's decoder: the one-pass check of a good frame decides as the rule-by-rule one.

A well-formed datagram is built in one pass of every rule; only a broken one goes through
the rules one by one to name the first it breaks. Both must decide alike on every datagram:
the same frame, or the same reason.
"""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings

from gateway.transport import udp_loopback
from gateway.transport.udp_loopback import MalformedDatagramError, decode_datagram
from tests.transport.test_udp_loopback_fuzz import DATAGRAMS


def _decide(datagram: bytes) -> can.Message | str:
    try:
        return decode_datagram(datagram, timestamp=2.5, is_rx=True)
    except MalformedDatagramError as error:
        return error.reason


@settings(max_examples=500)
@given(DATAGRAMS)
def test_the_one_pass_check_decides_as_the_rules_one_by_one(datagram: bytes) -> None:
    """Frame for frame and reason for reason, with and without the one-pass check."""
    fast = _decide(datagram)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(udp_loopback, "_well_formed_message", lambda *args: None)
        slow = _decide(datagram)
    if isinstance(fast, str) or isinstance(slow, str):
        assert fast == slow
    else:
        assert fast.equals(slow, timestamp_delta=None, check_channel=True,
                           check_direction=True)
        assert fast.timestamp == slow.timestamp == 2.5
