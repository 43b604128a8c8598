"""Studies at scale (issue 13): spec parsing, case keys, the Parquet store, Dask execution
with a worker killed mid-study, SIGINT then --resume, and the summary figures."""
from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from sioc.errors import OptionsError  # noqa: E402
from sioc.studies import (CaseParams, StudyDirError, StudySpecError, StudyStore, load_spec,  # noqa: E402
                          run_case, run_study)
from sioc.studies.case import PerturbedPlant, compiled_model  # noqa: E402
from sioc.studies.runner import TRACE_ENV, TRACE_TAG_ENV  # noqa: E402
from sioc.studies.summary import pareto_front, summarize  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SRC = str(ROOT / "src")


def _spec(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


TINY = """
[study]
name = "tiny"
save_results = true
[base]
t_final = 0.1
[grid]
Q_hat = [1e11, 1e12]
mass_scale = [1.0, 1.1]
"""


# ------------------------------------------------------------------------------------ spec
@pytest.mark.parametrize("text, key", [
    ("[base]\nmas_scale = 1.1\n", "base.mas_scale"),
    ("[bogus]\nx = 1\n", "bogus"),
    ("[study]\nnmae = 'x'\n", "study.nmae"),
    ("[base]\nt_final = '1.0'\n", "base.t_final"),
    ("[base]\ndelay_steps = 0.5\n", "base.delay_steps"),
    ("[base]\ndisturbance = 1\n", "base.disturbance"),
    ("[grid]\nmass_scale = []\n", "grid.mass_scale"),
    ("[grid]\nmass_scale = 1.1\n", "grid.mass_scale"),
    ("[grid]\nnoise_std = [0.0, 'big']\n", "grid.noise_std[1]"),
    ("[grid]\nplant = ['internal', 'gazebo']\n", "grid.plant"),
    ("[base]\nrobot = 'hexapod'\n", "base.robot"),
    ("[base]\nfriction = 0.1\n", "base.friction"),
    ("[random]\nn = 0\nuniform = { noise_std = [0, 1e-5] }\n", "random.n"),
    ("[random]\nn = 3\nuniform = { noise_std = [1e-5] }\n", "random.uniform.noise_std"),
    ("[random]\nn = 3\nuniform = { controller = [1, 2] }\n", "random.uniform.controller"),
    ("[random]\nn = 3\n", "random"),
    ("[study]\nretries = -1\n", "study.retries"),
])
def test_malformed_spec_names_the_key(tmp_path, text, key):
    with pytest.raises(StudySpecError) as ei:
        load_spec(_spec(tmp_path, text))
    assert isinstance(ei.value, OptionsError)
    assert ei.value.key == key
    assert key in str(ei.value)


def test_toml_syntax_error_is_a_spec_error(tmp_path):
    p = _spec(tmp_path, "[grid\nQ_hat = [1]\n")
    with pytest.raises(StudySpecError, match="TOML syntax"):
        load_spec(p)


def test_grid_is_a_product_in_order_and_keys_are_canonical_hashes(tmp_path):
    spec = load_spec(_spec(tmp_path, TINY))
    cases = spec.cases()
    assert [(c.Q_hat, c.mass_scale) for c in cases] == [(1e11, 1.0), (1e11, 1.1), (1e12, 1.0), (1e12, 1.1)]
    assert all(c.t_final == 0.1 for c in cases)
    c = cases[0]
    d = c.as_dict()
    canon = {k: ("inf" if isinstance(v, float) and math.isinf(v) else v) for k, v in d.items()}
    canon["actuator_limit"] = repr(math.inf)
    expect = hashlib.sha256(json.dumps(canon, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]
    assert c.key() == expect
    assert CaseParams(**dict(reversed(list(d.items())))).key() == c.key()      # key order does not matter
    assert CaseParams(**{**d, "t_final": 1}).key() == CaseParams(**{**d, "t_final": 1.0}).key()
    assert len({x.key() for x in cases}) == 4
    assert [x.key() for x in load_spec(_spec(tmp_path, TINY, "again.toml")).cases()] == [x.key() for x in cases]


def test_random_draws_are_seeded(tmp_path):
    text = ("[grid]\ndelay_steps = [0, 1]\n[random]\nn = 5\nseed = {seed}\n"
            "uniform = {{ noise_std = [0.0, 1e-5] }}\nchoice = {{ disturbance_known = [true, false] }}\n")
    a = load_spec(_spec(tmp_path, text.format(seed=3), "a.toml")).cases()
    b = load_spec(_spec(tmp_path, text.format(seed=3), "b.toml")).cases()
    c = load_spec(_spec(tmp_path, text.format(seed=4), "c.toml")).cases()
    assert len(a) == 10 and [x.key() for x in a] == [x.key() for x in b]
    assert [x.key() for x in a] != [x.key() for x in c]
    assert all(0.0 <= x.noise_std <= 1e-5 for x in a)
    assert {x.delay_steps for x in a} == {0, 1}


def test_shipped_specs_parse():
    # ur5_track.toml needs example-robot-data: tests/test_studies_files.py
    n = {p.name: len(load_spec(p).cases()) for p in (ROOT / "studies").glob("*.toml") if p.name != "ur5_track.toml"}
    assert n["serial_robustness.toml"] == 100 and n["delta_robustness.toml"] == 100
    assert n["serial_pareto.toml"] == 16
    assert n["delay_compensation.toml"] == 40


# ------------------------------------------------------------------------------------ case
class _FakePlant:
    """Integrator q_{k+1} = q_k + u (n = m = 1) recording the applied inputs."""

    name, eta, model, phi_max = "fake", 0.002, None, 0.0

    def __init__(self):
        self.initial = None

    def reset(self):
        from sioc.interfaces import PlantState
        self.q = np.zeros(1)
        return PlantState(0.0, self.q.copy(), np.zeros(1), np.zeros(1))

    def advance(self, u):
        from sioc.interfaces import PlantState
        self.q = self.q + u
        return PlantState(0.0, self.q.copy(), np.zeros(1), np.ones(1))


def test_perturbed_plant_delays_scales_and_saturates():
    p = PerturbedPlant(_FakePlant(), gain=2.0, limit=3.0, delay_steps=1)
    p.reset()
    outs = [p.advance(np.array([u])).q[0] for u in (1.0, 0.5, 4.0, 1.0)]
    assert [a[0] for a in p.applied] == [0.0, 2.0, 1.0, 3.0]    # delayed one step, x2, clipped at 3
    assert outs == [0.0, 2.0, 3.0, 6.0]
    assert p.advance(np.array([0.0])).p is not None             # momentum passed through without noise
    noisy = PerturbedPlant(_FakePlant(), noise_std=1e-3, seed=1)
    s0 = noisy.reset()
    assert s0.p is None and 0 < abs(s0.q[0]) < 1e-2 and noisy.true_q[0][0] == 0.0


def test_compiled_model_perturbation_scales_the_mass_matrix():
    nominal = compiled_model("serial_arm")
    assert compiled_model("serial_arm", 1.0, 1.0, 0.0) is nominal
    heavy = compiled_model("serial_arm", 1.1, 1.0)
    from sioc.robots import SERIAL_ARM_Q0 as q
    M0 = np.array(nominal.mass_matrix(q))
    M1 = np.array(heavy.mass_matrix(q))
    np.testing.assert_allclose(M1, 1.1 * M0, rtol=1e-12, atol=1e-15)
    inert = compiled_model("serial_arm", 1.0, 2.0)
    M2 = np.array(inert.mass_matrix(q))
    mass_rows = [i for i in range(M0.shape[0]) if i % 7 < 3]      # centroid coordinates: mass only
    np.testing.assert_allclose(M2[np.ix_(mass_rows, mass_rows)], M0[np.ix_(mass_rows, mass_rows)], rtol=1e-12)
    assert not np.allclose(M2, M0)


def test_case_row_matches_the_closed_loop_and_unavailable_peer_is_skipped():
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.robots import paper_disturbance
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    p = CaseParams(t_final=0.1)
    row = run_case(p)
    cm = compiled_model("serial_arm")
    ctrl = SymplecticIOC(cm, Circle(), IOCOptions(Q_hat=1e12, R_hat=1.0, u_min=-50.0, u_max=50.0, eta=0.002),
                         disturbance=paper_disturbance)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance)
    res = run_closed_loop(ctrl, plant, 0.1, disturbance=paper_disturbance)
    e = np.linalg.norm(res.error, axis=1)
    assert row["status"] == "completed" and row["key"] == p.key() and row["steps"] == 50
    assert row["error_rms_m"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-12)
    assert row["error_max_m"] == pytest.approx(float(e.max()), rel=1e-12)
    assert row["newton_iterations_max"] == int(res.iterations.max())
    sk = run_case(CaseParams(controller="acados", t_final=0.1))
    try:
        import acados_template  # noqa: F401
    except ImportError:
        assert sk["status"] == "skipped" and "acados" in sk["message"]


# ------------------------------------------------------------------------------------ execution
def _write_spec(tmp_path, n_q, t_final, name="s.toml"):
    qs = ", ".join(f"{q:.3e}" for q in np.logspace(10, 13, n_q))
    return _spec(tmp_path, f"[study]\nname = 'exec'\nretries = 3\n[base]\nt_final = {t_final}\n"
                           f"[grid]\nQ_hat = [{qs}]\n", name)


@pytest.mark.slow      # ~30 s (a 2-worker Dask cluster); CI runs it in make test-slow
def test_local_cluster_with_two_workers_runs_a_small_spec(tmp_path):
    spec = load_spec(_spec(tmp_path, TINY))
    rep = run_study(spec, tmp_path / "out", workers=2, progress=False)
    assert rep.workers == 2 and rep.written == 4 and not rep.errors
    rows = StudyStore(tmp_path / "out").rows()
    assert sorted(r["key"] for r in rows) == sorted(c.key() for c in spec.cases())
    assert all(r["status"] == "completed" and np.isfinite(r["error_rms_m"]) for r in rows)
    direct = run_case(spec.cases()[1])
    got = {r["key"]: r for r in rows}[direct["key"]]
    assert got["error_rms_m"] == direct["error_rms_m"] and got["mass_scale"] == 1.1
    from sioc.results import Result
    saved = Result.load(tmp_path / "out" / "results" / f"{direct['key']}.npz")      # the full Result, next to its row
    e = np.linalg.norm(saved.error_true, axis=1)
    assert float(np.sqrt(np.mean(e ** 2))) == pytest.approx(got["error_rms_m"], rel=1e-12)
    info = json.loads((tmp_path / "out" / "study.json").read_text())
    assert info["complete"] and info["rows"] == 4
    with pytest.raises(StudyDirError, match="--resume"):
        run_study(spec, tmp_path / "out", workers=1, progress=False)
    again = run_study(spec, tmp_path / "out", resume=True, progress=False)       # nothing left to do
    assert again.written == 0 and again.skipped_done == 4
    figs = summarize(tmp_path / "out")
    assert Path(figs["heatmap"]).stat().st_size > 0 and Path(figs["pareto"]).stat().st_size > 0
    md = Path(figs["table"]["md"]).read_text().splitlines()
    assert len(md) == 2 + 4 and md[0].startswith("| Q_hat | mass_scale")


def test_killing_a_worker_mid_study_keeps_every_case_exactly_once(tmp_path, monkeypatch):
    from distributed import Client, LocalCluster
    monkeypatch.setenv(TRACE_ENV, str(tmp_path / "trace"))
    monkeypatch.setenv(TRACE_TAG_ENV, "kill")
    spec = load_spec(_write_spec(tmp_path, 10, 1.0))
    keys = sorted(c.key() for c in spec.cases())
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=40) as cluster, Client(cluster) as client:
        out = tmp_path / "out"
        box = {}
        th = threading.Thread(target=lambda: box.setdefault("rep", run_study(spec, out, client=client,
                                                                              progress=False)))
        th.start()
        killed = None
        deadline = time.time() + 120
        while killed is None and time.time() < deadline and th.is_alive():
            busy = [w for w, ks in client.processing().items() if ks]
            if busy and len(StudyStore(out).completed_keys()) >= 1:
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed = pid
            time.sleep(0.05)
        th.join(300)
        assert killed is not None, "the study finished before a worker could be killed"
        assert killed not in client.run(os.getpid).values()                # the worker really died
    rep = box["rep"]
    files = sorted(p.name for p in (out / "rows").iterdir())
    assert files == [f"{k}.parquet" for k in keys]                         # every case, once
    rows = StudyStore(out).rows()
    assert sorted(r["key"] for r in rows) == keys and not rep.errors
    assert rep.written == len(keys) and all(r["status"] == "completed" for r in rows)


def _restore_sigint():
    # a launcher that runs the suite in the background (POSIX: SIGINT ignored in background
    # jobs without job control) would pass SIG_IGN on, and a Python started with SIGINT ignored
    # installs no KeyboardInterrupt handler: the study would not stop
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _cli(args, env):
    return subprocess.Popen([sys.executable, "-m", "sioc.cli", "study", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_restore_sigint)


@pytest.mark.slow      # ~15 s; CI runs it in make test-slow
def test_sigint_then_resume_completes_without_recomputing(tmp_path):
    spec_path = _write_spec(tmp_path, 16, 1.0)
    keys = {c.key() for c in load_spec(spec_path).cases()}
    out, trace = tmp_path / "out", tmp_path / "trace"
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
           TRACE_ENV: str(trace), TRACE_TAG_ENV: "first"}
    proc = _cli([str(spec_path), "--out", str(out), "--workers", "2", "--quiet", "--no-summary"], env)
    store = StudyStore(out)
    deadline = time.time() + 180
    while time.time() < deadline and proc.poll() is None and len(store.completed_keys()) < 3:
        time.sleep(0.05)
    assert proc.poll() is None, f"study ended before SIGINT: {proc.communicate()}"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    first = store.completed_keys()
    assert 3 <= len(first) < len(keys) and "--resume" in err
    env[TRACE_TAG_ENV] = "second"
    proc = _cli([str(spec_path), "--out", str(out), "--workers", "2", "--quiet", "--no-summary", "--resume"], env)
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    rep = json.loads(stdout)
    assert rep["skipped_done"] == len(first) and rep["written"] == len(keys) - len(first)
    assert store.completed_keys() == keys and len(list((out / "rows").iterdir())) == len(keys)
    second = {m.name.split(".")[0] for m in trace.iterdir() if m.name.split(".")[1] == "second"}
    assert second.isdisjoint(first)                        # no finished case computed again
    assert second == keys - first


# ------------------------------------------------------------------------------------ summary
def test_pareto_front_matches_brute_force():
    rng = np.random.default_rng(0)
    pts = [tuple(x) for x in rng.random((40, 2))]
    front = set(pareto_front(pts))
    brute = {i for i, (c, e) in enumerate(pts)
             if not any((c2 <= c and e2 <= e) and (c2, e2) != (c, e) for c2, e2 in pts)}
    assert front == brute
