"""The loop with whichever plant runs: the vehicle ECU reads the multi-body plant through the same interface as
the single-track plant, its compiled ticks are its Python ticks, and a plant leaving its valid range ends the run
with the event in the summary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canhil.bus.presets import get_preset
from canhil.cli import main
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract
from canhil.control.law import default_controller_path, load_controller
from canhil.ecu.runner import ControllerSpec, VehicleSpec, simulate
from canhil.errors import InputError
from canhil.trace.reader import LogReader
from canhil.vehicle.manoeuvres import Manoeuvre, Step, get_manoeuvre
from canhil.vehicle.plants import parse_plant

TRACKING = ("rms_yaw_error_deg_s", "peak_yaw_error_deg_s", "max_abs_vy_m_s", "max_abs_ay_m_s2", "max_abs_fyf_n")


def run(plant: str = "mb", scenario: Manoeuvre | None = None, *, record: bool = False, bus: str = "loaded",
        trace=None, law: str = "hinf"):
    vehicle = VehicleSpec(scenario=scenario or get_manoeuvre("slc"), preset=get_preset(bus), record=record,
                          plant=parse_plant(plant), trace=trace)
    return simulate(vehicle, ControllerSpec(controller=load_controller(default_controller_path(law))))


def test_the_compiled_ticks_of_the_multibody_plant_are_its_python_ticks_bit_for_bit():
    """A recorded run takes the Python tick (the series need it), an unrecorded one the compiled ticks."""
    fast, recorded = run(), run(record=True)
    assert {k: fast.summary[k] for k in TRACKING} == {k: recorded.summary[k] for k in TRACKING}
    assert fast.summary["commands_applied"] == recorded.summary["commands_applied"] > 500


def test_on_the_multibody_plant_the_speed_varies_and_the_sensors_report_it(tmp_path):
    result = run(record=True)
    s = result.summary
    assert s["plant"] == "mb:paper" and "plant_event" not in s
    vx = np.asarray(result.series["vx"])
    assert 0.02 < np.ptp(vx) < 0.5 and abs(vx.mean() - 30.0) < 0.1  # the lane change drags it below 30 m/s
    assert {"roll", "fz_lf", "fz_rr"} <= set(result.series)
    trace = tmp_path / "mb.log"  # the VehSpeed signal (0.125 m/s steps) shows it in a run that speeds up
    result = run(scenario=get_manoeuvre("slc").replace(accel=0.3), record=True, trace=trace)
    vx = np.asarray(result.series["vx"])
    dbc = default_dbc_path()
    contract = Contract.from_database(load_database(dbc), path=dbc)
    sensors = contract.sensors
    speeds = [sensors.decode(f.data, check=False)["VehSpeed"] for f in LogReader(trace)
              if f.can_id == sensors.frame_id and not f.error]
    resolution = sensors.by_name["VehSpeed"].scale
    assert len(set(speeds)) > 10
    assert np.abs(np.asarray(speeds) - vx[::10][:len(speeds)]).max() <= resolution  # what MB says, quantised
    assert run("st").summary["plant"] == "st"


def test_a_plant_leaving_its_valid_range_ends_the_run_with_the_event_and_no_nan():
    """The speed profile runs down to 0.5 m/s: MB's cruise controller follows it below 1 m/s at about 5 s."""
    crawl = Manoeuvre("crawl", "slowing to a crawl", 10.0, 1.5, 0.3, (Step(1.0, math.radians(0.2)),), accel=-0.1)
    result = run(scenario=crawl, record=True, bus="ideal")
    s = result.summary
    assert "below 1 m/s" in s["plant_event"]["what"] and 4.5 < s["plant_event"]["t_s"] < 5.5
    assert s["duration_s"] == pytest.approx(s["plant_event"]["t_s"], abs=0.011)  # ended at the next sample
    assert all(math.isfinite(v) for key in ("r", "vy", "vx", "fyf") for v in result.series[key])


def test_the_command_line_names_the_plant_and_refuses_bad_ones_in_one_line(capsys):
    assert main(["sim", "--plant", "mb", "--bus", "ideal", "--duration", "0.5"]) == 0
    assert "plant mb:paper" in capsys.readouterr().out
    for plant, needle in (("mb:nope", "unknown MB vehicle set 'nope'"),
                          ("car.fmu", "cannot read FMU car.fmu: not found"),
                          ("bicycle", "unknown plant kind 'bicycle'")):
        assert main(["sim", "--plant", plant, "--duration", "0.5"]) == 1
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1 and err.startswith("canhil sim: error:")


def test_the_plant_is_a_study_parameter_and_part_of_a_points_key():
    from canhil.study import space, tasks
    from canhil.study.runner import Settings

    grid = space.grid([space.parse_range("plant=st,mb")])
    assert [p["plant"] for p in grid] == ["st", "mb"]
    settings = Settings(base_preset=get_preset("loaded").to_dict(), dbc=str(default_dbc_path()), duration_s=1.0)
    study = settings.key_inputs()
    assert space.point_key(grid[1], study) != space.point_key(grid[0], study)
    with pytest.raises(InputError, match="parameter 'plant': 'nope' must be st, mb or mb:"):
        space.parse_range("plant=st,nope")
    row = tasks.run_task(grid[1], None, settings.base_preset, settings.dbc, settings.duration_s)
    assert row["error"] == "" and math.isfinite(row["rms_yaw_error_deg_s"]) and math.isnan(row["plant_event_t_s"])


def test_codesign_runs_its_manoeuvres_on_the_plant_it_is_given():
    from canhil.codesign.flow import codesign
    from canhil.codesign.network import Network

    net = Network.load(default_dbc_path(), get_preset("ideal"))
    result = codesign(net, law="lqr", manoeuvres=("step",), duration_s=1.5, plant=parse_plant("mb"))
    assert result.to_dict()["plant"] == "mb:paper" and result.runs
    st = codesign(net, law="lqr", manoeuvres=("step",), duration_s=1.5)
    assert result.runs[0].metrics["rms_yaw_error_deg_s"] != st.runs[0].metrics["rms_yaw_error_deg_s"]


def test_canhil_run_hands_the_plant_to_its_vehicle_process():
    from canhil.cli import build_parser
    from canhil.cli.run import _passthrough

    args = build_parser("run").parse_args(["run", "--interface", "socketcan", "--channel", "vcan0", "--plant",
                                           "mb:bmw-320i"])
    vehicle, controller = _passthrough(args)
    assert vehicle[vehicle.index("--plant") + 1] == "mb:bmw-320i" and "--plant" not in controller
