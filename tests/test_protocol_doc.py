"""``docs/protocol.md`` is enough to write a node of one's own: a gateway written from it alone
(``tests/protocol_gateway.py``, none of this project's packages) runs the lock step with
``rda vehicle`` over the hub, every one of its corrections is accepted, and the car drives as
with no assistance at all. Written first by a newcomer from the document, it found that the
document gave the correction's CRC over bytes 1..7 (it covers 1..3) and said nothing of SecOC.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rda.remote_hub import RemoteHub
from rda.simulation import simulate
from vehicle_sim.scenarios import SCENARIOS

GATEWAY = Path(__file__).resolve().parent / "protocol_gateway.py"
HANG_S = 120


def test_a_gateway_written_from_the_document_runs_the_lock_step(tmp_path: Path) -> None:
    stats = tmp_path / "vehicle.json"
    with RemoteHub() as hub:
        gateway = subprocess.Popen(
            [sys.executable, str(GATEWAY), "--channel", hub.url, "--idle-exit", "1.5"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            car = subprocess.run(
                [sys.executable, "-m", "rda.cli", "vehicle", "--clock", "sync", "--scenario",
                 "fig2", "--duration", "1", "--interface", "remote", "--channel", hub.url,
                 "--stats-json", str(stats)],
                capture_output=True, text=True, timeout=HANG_S,
            )  # fmt: skip
            out, err = gateway.communicate(timeout=HANG_S)
        finally:
            if gateway.poll() is None:
                gateway.kill()
                gateway.communicate()
    assert car.returncode == 0, car.stderr
    assert gateway.returncode == 0, err
    done = json.loads(out.strip().splitlines()[-1])
    assert done["project_modules"] == []  # the document, not this project's code
    assert done["hellos"] >= 1 and (done["first"], done["last"]) == (0, 99)
    v = json.loads(stats.read_text())
    assert v["cycles"] == 100 and v["sync_timeouts"] == 0
    assert v["e2e"]["GatewayCorrection"]["ok"] == done["answered"]  # the car ends at once
    assert v["secoc"]["ok"] == done["answered"]
    assert not {k: n for k, n in v["secoc"].items() if k != "ok" and n}
    assert "corrections refused" not in car.stderr
    assert v["commands_applied"] == 100
    alone = simulate(SCENARIOS["fig2"], "none", duration_s=1.0).summary
    assert v["max_abs_y_cg_m"] == alone["max_abs_y_cg_m"]  # a gateway that does nothing
