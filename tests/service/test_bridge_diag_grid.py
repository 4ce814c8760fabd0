"""GW_Diagnostics keeps its 100 ms grid in the service when the cyclic task skips cycles.

The grid rule itself is the node's (``tests/node``); here the real bridge on virtual
time stalls over the cycle a diagnostics frame was due in, and the frame must go out in
the first cycle that runs after the stall, then on the grid again.
"""

from __future__ import annotations

import pytest

from gateway.wire.frames import GatewayDiagnostics
from tests.service.virtual_rig import PERIOD_S, running_rig
from tests.service.virtual_time import VirtualClock, run

DIAG_EVERY = 10  # GW_Diagnostics' 100 ms over GW_InverterCommand's 10 ms (the DBC's)
STALL_S = 0.032  # the process gets no CPU over the cycle the diagnostics were due in


def test_a_diagnostics_frame_due_in_a_skipped_cycle_goes_out_in_the_next_cycle_run() -> None:
    """A 32 ms stall over the due cycle: sent right after the stall, then 100 ms grid."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            sched = rig.bridge.schedule
            assert sched is not None
            # The cycle before a diagnostics cycle is due next: the stall covers both.
            await rig.until(lambda: sched.index % DIAG_EVERY == DIAG_EVERY - 1)
            due = sched.index + 1
            skipped_before = sched.skipped
            stall_end_s = clock.now() + STALL_S
            clock.advance(STALL_S)
            await rig.run_partners(0.2)
            assert sched.skipped > skipped_before  # the due cycle never ran
            times = [t for t, _ in rig.sent(GatewayDiagnostics, stall_end_s)]
            # Not one period later: in the same wake-up as the late cycle after the stall.
            assert times[0] == pytest.approx(stall_end_s, abs=1e-9)
            assert times[1] == pytest.approx(sched.deadline(due + DIAG_EVERY), abs=1e-9)
            assert times[2] - times[1] == pytest.approx(DIAG_EVERY * PERIOD_S, abs=1e-9)
            assert len([t for t in times if t < times[1]]) == 1

    run(clock, main())
