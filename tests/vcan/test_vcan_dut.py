"""A user's controller object in ``canhil run`` on a real vcan0: the controller process loads it from its file
(``--controller-py``), the vehicle process judges against its u_max, and the parent writes the JUnit verdict
from both ECUs' summaries and the vehicle's series.

As in test_vcan_canhil.py the emulation runs ten times slower than real time under software emulation, with a
second of lateness allowed; what is asserted is function, not timing.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from junitparser import JUnitXml

from canhil.hil.floor import tracking_floor
from canhil.vehicle.manoeuvres import get_manoeuvre
from canhil.vehicle.params import VehicleParams

from .guests import Guest

SCRIPT = r"""
set -u
cat > "$OUT/my_controller.py" <<'EOF'
import canhil.hil as hil


class Pi:
    period_s = 0.01
    u_max = 1000.0

    def __init__(self):
        self.integral = 0.0

    def step(self, t_s, inputs):
        error = inputs["YawRate"] - hil.yaw_rate_reference(inputs["SteerWheelReq"], inputs["VehSpeed"])
        self.integral += error * self.period_s
        return {"FyfDemand": -40000.0 * error - 200000.0 * self.integral}
EOF
"$PYTHON" -m canhil run --interface socketcan --channel vcan0 --bus ideal --scenario slc --duration 2 --time-scale 10 \
    --max-lateness 1 --controller-py "$OUT/my_controller.py:Pi" --junit "$OUT/hil.xml" --summary "$OUT/run.json" \
    > "$OUT/run.txt" 2> "$OUT/run.err"
echo "run=$?" > "$OUT/rc.txt"
"""


def _prepare(out: Path) -> str:
    # the verdict's tracking floor (a cvxpy problem: minutes under software emulation) from this host's on-disk
    # cache, which the VM reads through its read-only view of the host
    tracking_floor(get_manoeuvre("slc"), VehicleParams(u1max=1000.0))
    return SCRIPT


GUEST = Guest("vcan-dut", _prepare, timeout_s=900)


@pytest.mark.vcan
@pytest.mark.slow
def test_canhil_run_loads_the_users_controller_and_writes_its_verdict(vcan_guests) -> None:
    out = vcan_guests(GUEST)
    rc = (out / "rc.txt").read_text()
    err = (out / "run.err").read_text()
    if "real time fell behind" in err:
        pytest.skip(f"the emulated host stalled beyond the lateness bound: {err.strip().splitlines()[-1]}")
    assert "run=0" in rc or "run=3" in rc, err  # 3: a check failed (timing under emulation is the host's)
    s = json.loads((out / "run.json").read_text())
    assert s["processes"] == {"vehicle_exit": 0, "controller_exit": 0}
    assert s["controller"]["dut"]["name"] == "my_controller.py:Pi" and s["u_max_n"] == 1000.0
    assert s["commands_applied"] > 0 and s["max_abs_fyf_demand_n"] <= 1000.0
    cases = {c.name for suite in JUnitXml.fromfile(str(out / "hil.xml")) for c in suite}
    assert cases == {"loop_closed", "limits_respected", "no_fallback", "no_faults", "no_oscillation", "tracking",
                     "loop_delay_bound"}
    assert ("run=0" in rc) == s["verdict"]["passed"]
