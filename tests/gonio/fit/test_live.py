"""LiveFitter as the acquisition loop drives it: batches in, refits in a worker, a clean stop."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from gonio import brdf
from gonio.errors import DataError
from gonio.fit import LiveFitter, live
from gonio.samples import BRDFSamples

TRUTH = {"alpha": 0.2, "f0": [0.9, 0.6, 0.3]}


@pytest.fixture
def stream(sim):
    """6000 noisy ggx samples, 1 % noise, in batches of 200 (one pose each)."""
    samples = sim(brdf.get("ggx"), TRUTH, n=6000, seed=8, noise=0.01, width=0.2)
    return [samples[k : k + 200] for k in range(0, 6000, 200)]


def live_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "gonio-live-fit"]


def test_refits_converge_on_the_truth_and_the_stop_leaves_no_thread(stream):
    fitter = LiveFitter(brdf.get("ggx"), every_samples=1000, target=0.01, stable=0.01)
    fitter.on_start({"run": "test"})
    seen_converged_at = None
    for k, batch in enumerate(stream):
        fitter.on_samples(batch)
        assert fitter.wait(timeout=60)
        if fitter.converged and seen_converged_at is None:
            seen_converged_at = (k + 1) * 200
    snap = fitter.snapshot()
    assert snap.refits >= 3
    assert snap.converged
    assert seen_converged_at is not None
    assert seen_converged_at < 6000
    for name, value in TRUTH.items():
        got, sd = np.atleast_1d(snap.params[name]), np.atleast_1d(snap.uncertainty[name])
        assert np.all(np.abs(got - np.atleast_1d(value)) < 5 * sd)
    fitter.on_stop("done")
    assert fitter.result is not None
    assert fitter.result.n_samples == 6000
    assert not live_threads()


def test_later_refits_start_warm_from_the_previous_parameters(stream, monkeypatch):
    calls = []
    real_fit = live.fit

    def spy(samples, model, **kwargs):
        calls.append((len(samples), kwargs.get("starts"), kwargs.get("start")))
        return real_fit(samples, model, **kwargs)

    monkeypatch.setattr(live, "fit", spy)
    fitter = LiveFitter(brdf.get("ggx"), every_samples=1000)
    fitter.on_start(None)
    previous = []
    for batch in stream[:15]:
        fitter.on_samples(batch)
        assert fitter.wait(timeout=60)
        if fitter.result is not None and (not previous or previous[-1] is not fitter.result):
            previous.append(fitter.result)
    fitter.on_stop("done")
    assert calls[0][1] == 3
    assert calls[0][2] is None
    assert len(calls) >= 3
    for (_, starts, start), before in zip(calls[1:], previous, strict=False):
        assert starts == 1
        assert start == dict(before.params)


def test_the_queue_never_blocks_the_loop_and_the_final_fit_sees_every_sample(stream):
    fitter = LiveFitter(brdf.get("ggx"), every_samples=200, queue_size=1)
    fitter.on_start(None)
    for batch in stream:  # no waiting: requests pile up faster than the worker fits
        fitter.on_samples(batch)
    fitter.on_stop("done")
    snap = fitter.snapshot()
    assert snap.n_received == 6000
    assert fitter.result.n_samples == 6000
    assert 1 <= snap.refits <= len(stream)
    assert not live_threads()


def test_an_error_in_the_worker_surfaces_at_on_stop(sim):
    model = brdf.get("ggx")
    good = sim(model, TRUTH, n=400, seed=1)
    sigma = np.array(good.sigma)
    sigma[5] = 0.0  # wls cannot weight this sample: the worker's fit raises
    bad = BRDFSamples(good.wi, good.wo, good.value, sigma=sigma)
    fitter = LiveFitter(model, every_samples=100, objective="wls")
    fitter.on_start(None)
    fitter.on_samples(bad)
    assert fitter.wait(timeout=60)
    assert "uncertainties are NaN or <= 0" in fitter.snapshot().error
    with pytest.raises(DataError, match="uncertainties are NaN or <= 0") as caught:
        fitter.on_stop("done")
    assert any("worker" in note for note in caught.value.__notes__)
    assert not live_threads()


def test_too_few_samples_never_start_a_refit(sim):
    model = brdf.get("lambert+ggx")
    fitter = LiveFitter(model, every_samples=1)
    fitter.on_start(None)
    fitter.on_samples(sim(model, {"rho": 0.2, "alpha": 0.2, "f0": 0.3}, n=3))  # needs 4
    fitter.on_stop("done")
    assert fitter.result is None
    assert fitter.snapshot().refits == 0
    assert not live_threads()


def test_time_alone_triggers_a_refit_when_samples_are_few(sim):
    model = brdf.get("ggx")
    samples = sim(model, TRUTH, n=300, seed=2)
    fitter = LiveFitter(model, every_samples=10**9, every_s=1e-9, final_fit=False)
    fitter.on_start(None)
    fitter.on_samples(samples[:150])
    fitter.on_samples(samples[150:])
    assert fitter.wait(timeout=60)
    assert fitter.snapshot().refits >= 1
    fitter.on_stop("done")


def test_batches_with_other_channels_are_refused_at_once(sim):
    model = brdf.get("ggx")
    fitter = LiveFitter(model)
    fitter.on_start(None)
    fitter.on_samples(sim(model, {"alpha": 0.2, "f0": [0.5, 0.5]}, n=10))
    with pytest.raises(DataError, match="channels"):
        fitter.on_samples(sim(model, {"alpha": 0.2, "f0": [0.5, 0.5, 0.5]}, n=10))
    fitter.on_stop("failed")
    assert not live_threads()


def test_a_second_run_starts_from_nothing(stream):
    fitter = LiveFitter(brdf.get("ggx"), every_samples=1000)
    fitter.on_start(None)
    for batch in stream[:10]:
        fitter.on_samples(batch)
    fitter.on_stop("done")
    fitter.on_start(None)
    assert fitter.snapshot().n_received == 0
    assert fitter.result is None
    fitter.on_samples(stream[0])
    fitter.on_stop("done")
    assert fitter.snapshot().n_received == 200
    assert not live_threads()
