"""The discretization bias of a fit (rodrun.fit.bias; issue 17 item 8).

Data: 1 s of a 1 -> 25 Hz chirp on the tip actuator, 1 kHz tip samples, 0.1 mm noise, step
1 ms; the model has N = 10 links (cheap), the "fine" plant N = 30 at the same arc-length
actuators. Measured with these data (``python benchmarks/bench_fit.py --bias`` prints the N = 20 /
N = 60 figures of the issue): the N = 10 fit is off the N = 30 plant by EI +6.2 %, BI +7.3 %,
rhoA -7.1 % (stderr 0.25 %), the bias estimate is +9.9 / +10.2 / -9.7 % against the continuum,
so +6.6 / +6.8 / -6.5 % against an N = 30 plant (factor 1 - 10/30).
"""

from __future__ import annotations

import numpy as np
import pytest

from rodrun import fit as F
from rodrun.fit import bias as B
from rodrun.model import RodParams
from rodrun.profiles import Chirp

N, N_FINE = 10, 30
TRUTH = np.array([0.12, 0.004, 0.9])
THREE = "model.EI,model.BI,model.rhoA"
SPEC = RodParams(EI=0.14, BI=0.003, rhoA=0.8, N=N, actuators=(N, N // 2))
T = np.round(np.arange(0.0, 1.0 + 1e-12, 1e-3), 12)
CHIRP = Chirp(f0=1.0, f1=25.0, duration=1.0, amplitude=[0.02, 0.0])
TIP = [F.Marker("@1.0", fraction=1.0)]
DT = 1e-3


def data_of(n_plant: int) -> F.MeasuredData:
    plant = RodParams(EI=0.12, BI=0.004, rhoA=0.9, N=n_plant, actuators=(n_plant, n_plant // 2))
    return F.open_loop_data(plant, CHIRP, T, TIP, dt=DT, noise=1e-4, rng=np.random.default_rng(3))


@pytest.fixture(scope="module")
def fine_fit():
    data = data_of(N_FINE)
    return data, F.fit_model(SPEC, data, F.parse_parameters(THREE, SPEC, data), dt=DT)


def test_fine_plant_offset_is_explained_by_the_bias_and_warned(fine_fit):
    _, res = fine_fit
    assert res.converged, res.message
    offset = res.value - TRUTH
    assert np.all(np.abs(offset) > 10 * res.stderr)  # the noise-only stderr does not cover it
    disc = res.discretization
    assert disc is not None and disc.converged and (disc.model_N, disc.finer_N) == (10, 20)
    expected = disc.bias * (1 - N / N_FINE)  # the bias against a plant of N_FINE links, not the continuum
    # first order in 1/N holds to ~6-9 % at N = 10 (higher-order terms; 2 % at N = 20): 10 % of the
    # offset plus 3 standard errors of noise
    assert np.all(np.abs(offset - expected) <= 0.1 * np.abs(expected) + 3 * res.stderr), (offset, expected)
    warned = [w for w in res.warnings if "discretization bias" in w]
    assert len(warned) == 3 and all(p in " ".join(warned) for p in THREE.split(","))
    report = res.as_dict()
    assert report["parameters"]["model.EI"]["discretization_bias"] == pytest.approx(disc.bias[0])
    assert report["discretization"]["finer_N"] == 20 and report["discretization"]["order"] == 1


def test_chord_equals_a_full_refit_at_2N(fine_fit):
    """The chord iterations (the N-model's Jacobian, 1-6 simulations at 2N) land where a full
    least-squares fit of the 2N model does (measured 0.05 % of the shift apart)."""
    data, res = fine_fit
    fine = B.finer_rod(SPEC)
    assert fine.N == 20 and fine.actuators == (20, 10)
    full = F.fit_model(fine, data, F.parse_parameters(THREE, fine, data), dt=DT, discretization=False)
    np.testing.assert_allclose(res.discretization.shift, full.value - res.value,
                               rtol=0.01, atol=0.1 * float(np.max(full.stderr)))


def test_same_N_plant_no_offset_but_the_same_model_bias(fine_fit):
    """Data of a plant with the model's own N: the fit has no offset (within 3 stderr), yet the bias
    estimate is that of the N = 10 model against the continuum, whatever produced the data (within
    10 % of the fine-plant one): it is a property of the model, so it still warns."""
    _, fine = fine_fit
    data = data_of(N)
    res = F.fit_model(SPEC, data, F.parse_parameters(THREE, SPEC, data), dt=DT)
    assert res.converged, res.message
    assert np.all(np.abs(res.value - TRUTH) <= 3 * res.stderr)
    np.testing.assert_allclose(res.discretization.bias, fine.discretization.bias, rtol=0.1)
    assert any("discretization bias" in w for w in res.warnings)


def test_warning_only_when_the_bias_dominates():
    disc = B.Discretization(20, 40, np.array([-1e-3, -1e-3]), B.bias_from_shift(np.array([-1e-3, -1e-3])), 3, True)
    assert list(disc.bias) == [2e-3, 2e-3]  # first order: p_N - p_inf = 2 (p_N - p_2N)
    out = B.bias_warnings(["model.EI", "model.BI"], ["N m^2", "N m^2 s"], np.array([0.12, 0.004]),
                          np.array([0.9e-3, 1.1e-3]), disc)  # 2.2 and 1.8 standard errors
    assert len(out) == 1 and out[0].startswith("model.EI: the N = 20 model's discretization bias +0.002 N m^2")


def test_finer_model_keeps_places_and_shape():
    from rodrun.model import node_positions

    assert B.finer_markers((F.Marker("5", node=5), F.Marker("@0.3", fraction=0.3)), 10) == (
        F.Marker("5", fraction=0.5), F.Marker("@0.3", fraction=0.3))
    theta = np.pi / 2 + 0.2 * np.sin(np.arange(N))
    init = B.finer_initial(F.InitialState("explicit", theta=tuple(theta)))
    fine = B.finer_rod(SPEC)
    p, q = node_positions(SPEC, theta), node_positions(fine, np.asarray(init.theta))
    np.testing.assert_allclose(q[::2], p, rtol=0, atol=1e-15)  # the same polyline, each link halved
