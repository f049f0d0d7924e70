"""rodrun statics / modes / validate / sim on the rod sections (issue 19, CLARIFICATIONS "Spatial rod"),
through the CLI in this process (typer's CliRunner), against closed forms independent of the solvers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from conftest import CIRCLE, invoke
from conftest import one_line as assert_one_line_error


def write(tmp_path, data, name="spec.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_spatial_end_moment_is_the_exact_discrete_helix(tmp_path):
    """GJ = EI, a dead world-frame moment M on the tip link: link i's tangent is Rot(M/|M|, i h |M|/EI) t0
    exactly (every joint carries M; see tests/test_spatial_statics.py), so nodes agree to Newton's 1e-9 m."""
    EI, L, N = 0.14, 0.275, 40
    M = np.array([0.25, -0.18, 0.12])
    M *= 1.25 * EI / (L * np.linalg.norm(M))  # 1.25 rad of turning
    spec = write(tmp_path, {"name": "helix", "model": {"kind": "spatial", "N": N, "L": L, "EI": EI, "GJ": EI,
                                                        "rhoI": 1e-5, "rhoJ": 2e-5},
                            "loads": [{"at": "tip", "force": [0.0, 0.0, 0.0], "moment": M.tolist()}]})
    r = invoke("statics", spec, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["converged"] and out["residual"] < 1e-8
    h, m = L / N, np.linalg.norm(M)
    t = Rotation.from_rotvec(np.outer(np.arange(1, N + 1) * h * m / EI, M / m)).apply([0.0, 0.0, 1.0])
    exact = np.vstack([np.zeros(3), h * np.cumsum(t, axis=0)])
    assert np.allclose(out["s"], h * np.arange(N + 1), rtol=0, atol=1e-15)
    assert np.abs(np.array(out["nodes"]) - exact).max() < 1e-9


def test_planar_end_moment_is_the_exact_discrete_arc(tmp_path):
    """Planar, no gravity, a dead moment M on the tip link: each joint carries M, so theta_i = theta_0 +
    i h M / EI exactly (k = EI / h) and the nodes are the chords of a circle of radius EI / M."""
    EI, L, N, M = 0.14, 0.275, 20, 0.3
    spec = write(tmp_path, {"name": "arc", "model": {"N": N, "L": L, "EI": EI, "gravity": [0.0, 0.0]},
                            "loads": [{"at": "tip", "force": [0.0, 0.0], "moment": M}]})
    out = json.loads(invoke("statics", spec, "--json").stdout)
    h = L / N
    theta = math.pi / 2 + np.arange(1, N + 1) * h * M / EI
    exact = np.vstack([np.zeros(2), h * np.cumsum(np.c_[np.cos(theta), np.sin(theta)], axis=0)])
    assert out["converged"] and np.abs(np.array(out["nodes"]) - exact).max() < 1e-9


def test_statics_of_the_full_circle_spec_reads_only_the_rod_sections(tmp_path):
    """circle.yaml (controller, observer, reference present) and the same rod with a controller that
    would be refused (two outputs, one actuator) both solve; the human summary names the tip."""
    r = invoke("statics", CIRCLE, "--input", "0.01,0.02")
    assert r.exit_code == 0, r.output
    assert "tip position" in r.stdout and "iterations" in r.stdout
    data = yaml.safe_load(CIRCLE.read_text())
    data["model"] = {**data.get("model", {}), "actuators": ["tip"]}
    data["reference"] = {"kind": "circle", "radius": 5.0}  # unreachable: sim would refuse it
    r = invoke("statics", write(tmp_path, data), "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["converged"]
    assert invoke("validate", write(tmp_path, data, "v.yaml")).exit_code == 2  # the full checks still refuse it


def test_statics_non_convergence_exits_3(tmp_path):
    spec = write(tmp_path, {"model": {"kind": "spatial", "N": 10, "rhoJ": 1e-5}})
    r = invoke("statics", spec, "--input", "50,50,-80,80")
    assert r.exit_code == 3
    assert_one_line_error(r.stderr, "did not converge")


@pytest.mark.parametrize("value, needle", [("1,2", "needs 4"), ("1,x,3,4", "not a comma-separated"),
                                           ("1,nan,3,4", "finite")])
def test_statics_bad_input_exits_2(tmp_path, value, needle):
    spec = write(tmp_path, {"model": {"kind": "spatial", "N": 10, "rhoJ": 1e-5}})
    r = invoke("statics", spec, "--input", value)
    assert r.exit_code == 2
    assert_one_line_error(r.stderr, "--input", value, needle)


def test_statics_negative_tension_exits_2(tmp_path):
    spec = write(tmp_path, {"model": {"N": 10, "tendons": [{"offset": 0.01, "end": "tip"}]}})
    r = invoke("statics", spec, "--input", "-1")
    assert r.exit_code == 2
    assert_one_line_error(r.stderr, "--input", "-1", "tensions")
    ok = json.loads(invoke("statics", spec, "--input", "1.0", "--json").stdout)
    # a positive tension on a left offset bends the rod counterclockwise: the tip moves to -x
    assert ok["converged"] and ok["residual"] < 1e-8 and ok["nodes"][-1][0] < 0


def test_statics_figure_is_a_png(tmp_path):
    spec = write(tmp_path, {"model": {"kind": "spatial", "N": 10, "rhoJ": 1e-5},
                            "loads": [{"at": "tip", "force": [0.0, 0.1, 0.0]}]})
    fig = tmp_path / "shape.png"
    r = invoke("statics", spec, "-o", fig)
    assert r.exit_code == 0, r.output
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_spatial_modes_torsion_frequency(tmp_path):
    """The first torsion frequency (1/4L) sqrt(GJ/rhoJ) of a clamped-free rod at N = 40 within 2 %
    (the discrete error falls like 1/N: tests/test_spatial_statics.py measures it <1 % at N = 160);
    frequencies ascending, damping ratios beside them."""
    L, GJ, rhoJ = 0.275, 0.1, 4e-5
    spec = write(tmp_path, {"model": {"kind": "spatial", "N": 40, "L": L, "EI": 0.14, "GJ": GJ, "rhoJ": rhoJ}})
    r = invoke("modes", spec, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    f = np.array(out["frequencies_hz"])
    assert len(f) == 3 * 40 and len(out["damping_ratios"]) == len(f) and np.all(np.diff(f) >= 0)
    exact = math.sqrt(GJ / rhoJ) / (4 * L)
    assert abs(f[np.argmin(np.abs(f - exact))] / exact - 1) < 0.02


def test_validate_prints_the_constants_derived_from_section(tmp_path):
    E, nu, rho, r0 = 2e9, 0.4, 1100.0, 0.003
    spec = write(tmp_path, {"model": {"kind": "spatial", "N": 8,
                                      "section": {"E": E, "nu": nu, "density": rho, "outer_radius": r0}},
                            "plant": {"scale": {"stiffness": 0.9}}})
    r = invoke("validate", spec)
    assert r.exit_code == 0, r.output
    lines = r.stdout.split("# derived (computed once from the fields above):\n")[1].splitlines()
    derived = yaml.safe_load("\n".join(ln[4:] for ln in lines if ln.startswith("#   ")))
    I = math.pi / 4 * r0 ** 4  # noqa: E741
    assert derived["model"]["EI1"] == pytest.approx(E * I, rel=1e-12)
    assert derived["model"]["GJ"] == pytest.approx(E / (2 * (1 + nu)) * 2 * I, rel=1e-12)
    assert derived["model"]["rhoJ"] == pytest.approx(rho * 2 * I, rel=1e-12)
    assert derived["plant"]["EI2"] == pytest.approx(0.9 * E * I, rel=1e-12)
    assert derived["plant"]["GJ"] == pytest.approx(0.9 * E / (2 * (1 + nu)) * 2 * I, rel=1e-12)


def test_spatial_spec_errors_name_the_field(tmp_path):
    r = invoke("validate", write(tmp_path, {"model": {"kind": "spatial", "rhoJ": 1e-5},
                                            "loads": [{"at": "tip", "force": [1.0, 0.0]}]}))
    assert r.exit_code == 2
    assert_one_line_error(r.stderr, "loads[0].force", "3 components")
    r = invoke("validate", write(tmp_path, {"model": {"kind": "spatial", "rhoJ": 1e-5},
                                            "plant": {"EI": 0.1, "scale": {"stiffness": 0.9}}}, "b.yaml"))
    assert r.exit_code == 2
    assert_one_line_error(r.stderr, "plant.EI", "scale.stiffness")


def test_a_figure_of_another_format_is_refused_before_the_solve_and_a_run_directory_is_a_spec(tmp_path):
    bad = invoke("statics", CIRCLE, "-o", tmp_path / "shape.xyz")
    assert bad.exit_code == 2 and not (tmp_path / "shape.xyz").exists()
    assert_one_line_error(bad.stderr, "statics -o", "shape.xyz")
    run_dir = tmp_path / "run"
    assert invoke("sim", CIRCLE, "--set", "sim.duration=0.01", "--out", run_dir, "-q").exit_code == 0
    from_dir = invoke("statics", run_dir, "--json")
    from_yaml = invoke("statics", CIRCLE, "--json")
    assert from_dir.exit_code == 0, from_dir.stderr
    assert json.loads(from_dir.stdout)["nodes"] == json.loads(from_yaml.stdout)["nodes"]


def test_modes_refuses_an_eigenproblem_too_large_to_build(tmp_path):
    from rodrun.cli import MODES_MAX_UNKNOWNS

    spatial = write(tmp_path, {"name": "big", "model": {"kind": "spatial", "N": MODES_MAX_UNKNOWNS // 3 + 1, "rhoI": 2e-5}})
    for spec, sets in ((spatial, []), (CIRCLE, ["--set", f"model.N={MODES_MAX_UNKNOWNS + 1}", "--set", "plant.N=null"])):
        res = invoke("modes", spec, *sets, "--json")
        assert res.exit_code == 2 and res.stdout == ""
        assert_one_line_error(res.stderr, "plant.N: modes solves a dense eigenproblem")
