"""Trial logs edited for the refusal tests: a copy of a trial's CAN log without some frames."""
from pathlib import Path

import can


def copy_log_without(trial: Path, out: Path, arbitration_id: int) -> Path:
    """``out/frames.blf``: the frames of ``trial``'s log except those with ``arbitration_id``; returns ``out``."""
    out.mkdir()
    writer = can.BLFWriter(str(out / "frames.blf"))
    for msg in can.BLFReader(str(trial / "frames.blf")):
        if msg.arbitration_id != arbitration_id:
            writer.on_message_received(msg)
    writer.stop()
    return out
