"""The paper's closed loop on spatial rods (issue 21): in a plane it is the planar loop; 3D tracking.

The in-plane comparison runs two different arithmetics (the spatial kernels with quaternions, the planar ones
with angles) of the same discrete model, so it is compared over a horizon short enough that round-off cannot
grow (CLARIFICATIONS: the PD start-up amplifies ~1e6 per 100 ticks; 50 ticks of sliding mode stay far below).
"""

from __future__ import annotations

import numpy as np
import pytest

from rodrun.sim import simulate
from rodrun.spec import parse_spec

# the planar circle task and its spatial twin: rod along +y, d1 = +z (the plane's normal), d2 = +x; the
# moments about d1 are the planar point moments; the circle in the x-y plane
PLANAR = {"model": {"N": 10}, "plant": {"scale": {"density": 1.1, "stiffness": 0.9, "damping": 0.9}},
          "sim": {"duration": 0.005}}
SPATIAL_MODEL = {"kind": "spatial", "N": 10, "EI": 0.14, "rhoA": 0.8, "rhoI": 0.0, "rhoJ": 1e-6,
                 "base": {"position": [0.0, 0.0, 0.0], "direction": [0.0, 1.0, 0.0], "normal": [0.0, 0.0, 1.0]},
                 "actuators": [{"at": "tip", "axes": ["d1"]}, {"at": "mid", "axes": ["d1"]}]}


def _twin(planar_extra=None, spatial_ref=None, **spatial_extra):
    p = parse_spec({**PLANAR, **(planar_extra or {})})
    ref = p.reference
    s = parse_spec({**PLANAR, "model": SPATIAL_MODEL, "controller": {},
                    "reference": spatial_ref or {"kind": "circle", "center": [ref.center[0], ref.center[1], 0.0],
                                                 "radius": ref.radius, "frequency": ref.frequency,
                                                 "axes": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]},
                    **spatial_extra})
    return p, s


@pytest.mark.parametrize("method, linearization", [("ros2", "consistent"), ("euler", "consistent"),
                                                   ("ros2", "instantaneous")])
def test_in_plane_spatial_loop_is_the_planar_loop(method, linearization):
    """50 ticks of the paper's circle (10 % mismatch, tip-only sensing, observer from an arc): plant nodes to
    1e-9 m, inputs to 1e-9 relative, z at round-off (< 1e-15 m)."""
    extra = {"sim": {"duration": 0.005, "method": method}, "controller": {"linearization": linearization}}
    p, s = _twin(extra, **extra)
    a, b = simulate(p).channels, simulate(s).channels
    assert a["/plant"]["x"].shape == b["/plant"]["x"].shape == (50, 11)
    for fld in ("x", "y"):
        assert np.max(np.abs(a["/plant"][fld] - b["/plant"][fld])) < 1e-9, fld
        assert np.max(np.abs(a["/estimate"][fld] - b["/estimate"][fld])) < 1e-9, fld
    assert np.max(np.abs(b["/plant"]["z"])) < 1e-15  # round-off of the quaternion products only
    ua, ub = a["/control"]["u"], b["/control"]["u"]
    assert np.max(np.abs(ua - ub)) < 1e-9 * np.max(np.abs(ua))
    assert np.max(np.abs(a["/output"]["error"] - b["/output"]["error"][:, :2])) < 1e-9


def _tip_rms(channels, t0):
    out = channels["/output"]
    keep = out["t"] >= t0 - 1e-12
    e = out["error"][keep]
    assert e.shape[1] == 3
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def _spatial_circle(change):
    """configs/spatial/circle.yaml with ``change`` merged in (a section's dict fields updated, other values
    replaced), 0.6 s."""
    from pathlib import Path

    import yaml

    spec = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "spatial" / "circle.yaml").read_text())
    for section, fields in change.items():
        if not isinstance(fields, dict):
            spec[section] = fields
            continue
        for k, v in fields.items():
            if isinstance(v, dict):
                spec[section].setdefault(k, {}).update(v)
            else:
                spec.setdefault(section, {})[k] = v
    spec["sim"]["duration"] = 0.6
    return spec


@pytest.mark.parametrize("change", [
    {},  # the shipped task, shortened
    {"model": {"N": 40}},  # N-independence of the consistent form at dt = 1e-4
    {"plant": {"N": 40}},  # a finer plant than the model
    {"model": {"gravity": [3.0, -5.0, -7.0]}},  # gravity in any direction (model and plant)
    {"sensors": {"position_noise": 1e-5, "velocity_noise": 1e-3}},
    {"plant": {"scale": {"density": 1.2, "stiffness": 0.85, "damping": 0.8}}},
])
def test_spatial_circle_tracks_in_3d(change):
    """configs/spatial/circle.yaml over [0.3, 0.6] s: the 3D tip error RMS within the README's bound
    (0.5 mm, issue 21; the shipped task measures 0.050 mm over [0.3, 2] s)."""
    spec = _spatial_circle(change)
    spec["metrics"] = {"window": [0.3, 0.6]}
    res = simulate(parse_spec(spec))
    assert res.end.status == "completed", res.end.message
    assert _tip_rms(res.channels, 0.3) < 0.5e-3


def test_tendon_robot_circles_with_one_sided_tensions():
    """configs/spatial/tdcr_circle.yaml to 1.5 s (window [1, 1.5] s): 3D tip RMS within the issue's 1 mm
    (the shipped 3 s run measures 0.034 mm over [1, 3] s), every applied tension within [0.5, 20] N, and
    the allocation holding tendons at T_min (one-sided inputs at work)."""
    from pathlib import Path

    from rodrun.spec import load_spec

    spec = Path(__file__).resolve().parents[1] / "configs" / "spatial" / "tdcr_circle.yaml"
    res = simulate(load_spec(spec, ["sim.duration=1.5", "metrics.window=[1.0, 1.5]"]))
    assert res.end.status == "completed", res.end.message
    assert _tip_rms(res.channels, 1.0) < 1e-3
    u, active = res.channels["/control"]["u"], res.channels["/control"]["active"]
    assert u.shape[1] == 6 and np.all(u >= 0.5) and np.all(u <= 20.0)
    assert np.any(active == -1)


def test_in_plane_spatial_circle_over_the_whole_run_has_the_planar_metrics_of_its_branch():
    """configs/circle.yaml (0.6 s, the baseline's set) and its spatial twin: over the whole run round-off
    picks one of the task's two S-shape branches (issue 17; the two arithmetics differ in the last bits), so
    the twin's metrics are compared with the planar baseline's values of the branch it took, within the
    baseline's round-off tolerances."""
    from pathlib import Path

    from rodrun.geometry import mid_offsets
    from rodrun.metrics import load_baseline, tolerance
    from rodrun.metrics.streaming import compute_metrics, shape_branch
    from rodrun.spec import load_spec

    root = Path(__file__).resolve().parents[1]
    base = load_baseline(root / "baselines" / "circle.json")
    planar = load_spec(root / "configs" / "circle.yaml", base["set"])
    ref = planar.reference
    spatial = parse_spec({"model": {**SPATIAL_MODEL, "N": 20}, "plant": {"scale": {"density": 1.1, "stiffness": 0.9,
                                                                                   "damping": 0.9}},
                          "observer": {"sensed_nodes": ["tip"]}, "controller": {},
                          "reference": {"kind": "circle", "center": [ref.center[0], ref.center[1], 0.0],
                                        "radius": ref.radius, "frequency": ref.frequency,
                                        "axes": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]},
                          "sim": {"duration": 0.6}})
    res = simulate(spatial)
    pl = res.channels["/plant"]
    keep = pl["t"] >= 0.3 - 1e-12
    branch = shape_branch(mid_offsets(pl["x"][keep], pl["y"][keep]), spatial.resolved.plant.L)
    assert branch in base["branches"], branch
    m = compute_metrics(res.channels, res.end, (0.3, None), kind="spatial")
    for metric in ("tip_error_rms", "tip_error_max", "torque_rms", "torque_max", "torque_rate_rms",
                   "estimation_error_rms", "settle_time"):
        entry = base["metrics"][metric]
        value = entry["values"][branch]
        assert abs(m[metric] - value) <= tolerance(entry, value, branch), (metric, m[metric], value)
    # sliding_rms is a mean over the outputs: the twin's third (z) component is 0, so it is sqrt(2/3) of the planar
    entry = base["metrics"]["sliding_rms"]
    value = entry["values"][branch] * np.sqrt(2.0 / 3.0)
    assert abs(m["sliding_rms"] - value) <= tolerance(entry, value, branch)


@pytest.mark.parametrize("name, change, bound", [
    ("pd", {"controller": {"outer": {"kind": "pd"}}}, 6e-3),  # eq. (14): the planar PD circle measures 4.5 mm
    ("instantaneous", {"controller": {"linearization": "instantaneous"}}, 0.5e-3),
    ("sampled 5 kHz", {"controller": {"rate_hz": 5000.0}}, 0.5e-3),
    ("actuator lag", {"controller": {"actuator_lag": 5e-4}}, 0.5e-3),
    ("torque limit", {"controller": {"torque_limit": 5.0}}, 0.5e-3),
    ("sensors 1 kHz", {"sensors": {"rate_hz": 1000.0}}, 0.5e-3),
    ("euler", {"sim": {"method": "euler"}}, 0.5e-3),
    ("disturbance", {"disturbances": [{"node": "mid", "force": [0.5, 0.0, 0.0], "moment": [0.0, 0.01, 0.0],
                                       "t_start": 0.35, "t_end": 0.45}]}, 0.5e-3),
])
def test_everything_the_planar_loop_has_works_in_3d(name, change, bound):
    """The spatial circle (0.6 s, window [0.3, 0.6] s) with each feature of the planar loop: measured 4.2 mm
    (PD), 0.10 (instantaneous), 0.065 (5 kHz ZOH), 0.058 (lag), 0.059 (limit 5 N m), 0.44 (1 kHz sensing),
    0.052 (euler), 0.059 mm (disturbance)."""
    res = simulate(parse_spec(_spatial_circle(change)))
    assert res.end.status == "completed", res.end.message
    assert _tip_rms(res.channels, 0.3) < bound
    if name == "torque limit":
        u = res.channels["/control"]["u"]
        assert np.max(np.abs(u)) <= 5.0 and np.any(res.channels["/control"]["active"] != 0)
