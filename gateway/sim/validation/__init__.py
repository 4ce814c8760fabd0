"""Vehicle-model validation against a recorded drive (the paper's section 3, Fig. 8).

- :mod:`.recorded`: the needed frames of a CAN log, decoded by the project's codec;
- :mod:`.compare`: the double-track model driven by the recorded inputs, the metrics
  (RMS error, peak error, phase lag) and the pass/fail verdict;
- :mod:`.outputs`: ``validate.csv``, ``validate.json``, the summary text;
- :mod:`.plot`: ``validate.png`` (matplotlib).

The log is read by the caller (``asr-gateway validate`` uses the replay's reader), so this
package takes any iterable of ``can.Message``.
"""

from gateway.sim.validation.compare import SignalMetrics, Thresholds, Validation, validate
from gateway.sim.validation.recorded import RecordedDrive, ValidationError, read_drive

__all__ = [
    "RecordedDrive",
    "SignalMetrics",
    "Thresholds",
    "Validation",
    "ValidationError",
    "read_drive",
    "validate",
]
