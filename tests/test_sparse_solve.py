"""The sparse Newton solve (issue 11): static-pivot sparse LU of J (eq 34) with a dense
partial-pivoting fallback.  Checked against the dense LU path (same trajectories to
1e-12), SciPy's SuperLU (same solutions) and a forced small pivot (fallback counted)."""
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).parent))

from sioc.compiled import compile_model, consistent_initial_state  # noqa: E402
from sioc.controllers.ioc import IOCOptions, SymplecticIOC  # noqa: E402
from sioc.integrators import StepOptions  # noqa: E402
from sioc.integrators.symplectic import SymplecticStepper  # noqa: E402


@pytest.fixture(scope="module")
def chain5():
    from test_core_c import spatial_chain
    return compile_model(spatial_chain(5))


@pytest.fixture(scope="module")
def four_bar():
    import warnings
    from test_redundant import four_bar as fb
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compile_model(fb())


def _run_stepper(cm, mode, steps=60, tau=0.0):
    st = SymplecticStepper(cm, StepOptions(eta=0.002, eps=1e-10))
    st.lib.set_solver(st._ws, mode, tau)
    s0 = consistent_initial_state(cm)
    q, p, lam = s0.q.copy(), s0.p.copy(), s0.lam.copy()
    rng = np.random.default_rng(3)
    u = 0.5 * rng.standard_normal(cm.sizes.m)
    out, fallbacks = [], 0
    for k in range(steps):
        r = st.step(q, p, lam, 0.002 * k, u=u)
        q, lam, p = r.q, r.lam, r.p
        fallbacks += int(st._info[4])
        out.append(np.concatenate([q, p]))
    return np.array(out), fallbacks


MODELS = ["arm", "delta_tr", "chain5", "four_bar"]


@pytest.mark.parametrize("name", MODELS)
def test_sparse_step_trajectory_equals_dense(request, name):
    cm = request.getfixturevalue(name)
    sp, fb_sp = _run_stepper(cm, "sparse")
    de, fb_de = _run_stepper(cm, "dense")
    assert fb_sp == 0 and fb_de == 0
    n = cm.sizes.n
    _assert_same_trajectory(sp[:, :n], de[:, :n], sp[:, n:], de[:, n:])
    assert np.abs(sp[-1, :n] - sp[0, :n]).max() > 1e-6          # the system really moved


def _assert_same_trajectory(q_a, q_b, p_a, p_b, eta=0.002):
    """q to 1e-12 (q ~ 1 m / 1 rad); p_{k+1} = 2 M (q_{k+1} - q_k)/eta - p_k amplifies the
    last-bit rounding of q by 2 M / eta (measured on the delta: dq 1e-16 -> dp 2e-14 in one
    step, 4e-12 after 60), so p is compared at the same 1e-12 after dividing by 2/eta."""
    assert np.abs(q_a - q_b).max() <= 1e-12 * max(1.0, np.abs(q_b).max())
    assert np.abs(p_a - p_b).max() * (eta / 2) <= 1e-12 * max(1.0, np.abs(p_b).max())


def _ioc_run(cm, mode, tau=0.0, steps=40):
    s0 = consistent_initial_state(cm)
    y0 = np.asarray(cm.output(s0.q), dtype=float).ravel()
    ref = lambda t: y0 + 0.02 * np.array([np.sin(3 * t), 1 - np.cos(3 * t), 0.5 * np.sin(2 * t)])[:len(y0)]
    ctrl = SymplecticIOC(cm, ref, IOCOptions(Q_hat=1e8, R_hat=1.0, u_min=-5.0, u_max=5.0))
    ctrl.lib.set_solver(ctrl._ws, mode, tau)
    plant = SymplecticStepper(cm, StepOptions(eta=ctrl.options.eta, eps=1e-10))
    ctrl.reset(s0)
    from sioc.controllers.base import PlantState
    q, p, lam = s0.q.copy(), s0.p.copy(), s0.lam.copy()
    us, fbs = [], 0
    for k in range(steps):
        t = k * ctrl.options.eta
        u = ctrl.step(t, PlantState(t, q, np.zeros(cm.sizes.n), p))
        fbs += ctrl.stats.fallbacks
        r = plant.step(q, p, lam, t, u=u)
        q, lam, p = r.q, r.lam, r.p
        us.append(np.concatenate([u, q]))
    return np.array(us), fbs


@pytest.mark.parametrize("name", ["arm", "delta_tr", "chain5"])
def test_sparse_ioc_closed_loop_equals_dense(request, name):
    cm = request.getfixturevalue(name)
    sp, fb_sp = _ioc_run(cm, "sparse")
    de, fb_de = _ioc_run(cm, "dense")
    assert fb_sp == 0 and fb_de == 0
    m = cm.sizes.m
    # the states agree to 1e-12 over the whole closed loop; the input is a high-gain
    # (Q_hat = 1e8) function of the measured q, so the last-bit differences of q come back
    # in u amplified (measured on the delta: 1e-14 at step 0, 9e-12 at step 40): u is
    # compared to 1e-12 over the first 10 steps
    assert np.abs(sp[:, m:] - de[:, m:]).max() <= 1e-12 * max(1.0, np.abs(de[:, m:]).max())
    assert np.abs(sp[:10, :m] - de[:10, :m]).max() <= 1e-12 * max(1.0, np.abs(de[:, :m]).max())


def test_forced_fallback_is_counted_and_exact(chain5):
    """tau > 1 rejects every static pivot: every factorization is the dense one (counted in
    info[4] and in the controller's StepStats.fallbacks), so the run equals the dense one."""
    fo, fb = _run_stepper(chain5, "sparse", steps=10, tau=2.0)
    de, _ = _run_stepper(chain5, "dense", steps=10)
    assert fb >= 10
    assert np.array_equal(fo, de)
    _, fbs = _ioc_run(chain5, "sparse", tau=2.0, steps=3)
    assert fbs >= 3


def _newton_system(cm, diagnostics: bool = False):
    lib = cm.library("midpoint", diagnostics=diagnostics)
    ws = lib.workspace()
    s0 = consistent_initial_state(cm)
    rng = np.random.default_rng(0)
    x = np.concatenate([s0.q + 1e-3 * rng.standard_normal(cm.sizes.n), 0.1 * rng.standard_normal(cm.sizes.s)])
    F, J = lib.eval_newton_sparse(ws, s0.q, s0.p, x, 0.0, 0.002)
    return lib, ws, F, J


@pytest.mark.parametrize("name", MODELS)
def test_sparse_solve_matches_superlu(request, name):
    lib, ws, F, J = _newton_system(request.getfixturevalue(name))
    Jd = J.toarray()
    st, x, fb = lib.newton_solve(ws, J, F)
    ref = spla.splu(J.tocsc()).solve(F)
    assert st == 0 and fb == 0
    assert np.abs(x - ref).max() <= 1e-9 * np.abs(ref).max()
    # backward error of the static-pivot LU, as small as the dense LU's
    scale = np.abs(Jd).max() * np.abs(x).max()
    assert np.abs(Jd @ x - F).max() <= 1e-13 * scale


def test_small_static_pivot_falls_back(chain5):
    """A J whose first static pivot is (numerically) tiny: the threshold test rejects it, the
    dense partial-pivoting LU solves the system (fallback = 1), and the solution is right."""
    lib, ws, F, J = _newton_system(chain5)
    J = J.tolil()
    p, q = int(lib.pivot_order[0]), int(lib.pivot_cols[0])
    J[p, q] = 1e-14 * J[p, q]
    J = J.tocsc()
    st, x, fb = lib.newton_solve(ws, J, F)
    assert st == 0 and fb == 1
    ref = spla.splu(J).solve(F)
    assert np.abs(x - ref).max() <= 1e-8 * np.abs(ref).max()


@pytest.mark.parametrize("name", MODELS)
def test_stale_scale_never_causes_a_fallback(request, name):
    """The pivot test's equilibration is warm-started from the workspace's previous J (one
    Ruiz sweep instead of six from d = 1); a stale scale that fails the test is recomputed
    from scratch before the dense fallback.  A J rescaled by 1e+-6 on a third of its rows
    and columns right after J: no fallback (as with a fresh workspace) and the same
    solution bits (the scale enters the test only, never the factors)."""
    cm = request.getfixturevalue(name)
    lib, ws, F, J = _newton_system(cm)
    rng = np.random.default_rng(4)
    nx = J.shape[0]
    d = np.where(rng.random(nx) < 1 / 3, 10.0 ** rng.choice([-6, 6], nx), 1.0)
    import scipy.sparse as sps
    J2 = (sps.diags(d) @ J @ sps.diags(d)).tocsc()
    st, x, fb = lib.newton_solve(ws, J, F)             # leaves J's scale in ws
    assert st == 0 and fb == 0
    st, x_warm, fb_warm = lib.newton_solve(ws, J2, F)
    st2, x_fresh, fb_fresh = lib.newton_solve(lib.workspace(), J2, F)
    assert st == st2 == 0 and fb_warm == fb_fresh == 0
    assert np.array_equal(x_warm, x_fresh)


@pytest.mark.parametrize("name", MODELS)
def test_straight_line_lu_equals_the_table_form(request, name):
    """The numeric factorization in use (straight-line code for these small models) gives the
    same L and U, to the last bit, as the table form of the Crout factorization (dot products
    over the compile-time term tables, in a small model's diagnostics build only), both accept
    the same static pivots, and the straight-line solve gives the bits of the table form's."""
    lib, ws, F, J = _newton_system(request.getfixturevalue(name), diagnostics=True)
    c = lib.sparse_factor_compare(ws, J)
    assert c["straight_line"]
    assert (c["code"], c["code_tab"]) == (0, 0)
    assert c["d_tab"] == 0.0 and c["d_solve"] == 0.0
    lib.set_solver(ws, "sparse", 2.0)     # tau > 1: the first pivot with an L column fails
    c = lib.sparse_factor_compare(ws, J)
    assert c["code"] == c["code_tab"] > 0


@pytest.mark.parametrize("name", MODELS)
def test_incremental_pivot_analysis_equals_the_dense_reference(request, name):
    """sparse.diagonal_markowitz (updates only the pivot's neighbours) gives the same static
    pivot sequence and tables as the dense reference implementation, on the samples the
    library was analysed with; and the library's tables are that sequence."""
    import casadi as cs
    from sioc.compiled import functions, sparse
    cm = request.getfixturevalue(name)
    res = cm.step_residual("midpoint")
    outs = res(*res.sx_in())
    Jsp = cs.sparsify(outs[1])
    newton = cs.Function("newton", res.sx_in(), [outs[0], Jsp])
    pat = sparse.SparsePattern.from_casadi(Jsp.sparsity())
    z = cm.sizes
    samples = functions._newton_matrix_samples(cm, newton, z.n, z.s, z.d, z.nf)
    assert len(samples) == 3
    fast = sparse.diagonal_markowitz(pat, samples)
    ref = sparse.diagonal_markowitz_dense(pat, samples)
    for key in ("perm", "lp", "li", "up", "ui", "ap", "ai", "asrc"):
        assert np.array_equal(getattr(fast, key), getattr(ref, key)), key
    assert np.array_equal(cm.library("midpoint").pivot_order, ref.perm)
    none = sparse.diagonal_markowitz(pat, [])
    assert np.array_equal(none.perm, sparse.diagonal_markowitz_dense(pat, []).perm)


def _assert_same_lu_as_inline(cm, ref, straight_line: bool, form: str | None = None) -> None:
    """The factorization in use in ``cm``'s library (straight-line or not, as given) has the
    table form's factors, pivot failures (a threshold of 2 fails a pivot) and solve (trivially
    so when the table form is the one in use), and 20 symplectic steps give the trajectory
    bits of ``ref`` (the inline form)."""
    lib, ws, F, J = _newton_system(cm, diagnostics=True)
    c = lib.sparse_factor_compare(ws, J)
    assert c["straight_line"] == straight_line and (c["code"], c["code_tab"]) == (0, 0)
    assert form is None or c["factor_form"] == form
    assert c["d_tab"] == 0.0 and c["d_solve"] == 0.0
    lib.set_solver(ws, "sparse", 2.0)
    c = lib.sparse_factor_compare(ws, J)
    assert c["code"] == c["code_tab"] > 0
    a, fa = _run_stepper(cm, "sparse", steps=20)
    b, fb = _run_stepper(ref, "sparse", steps=20)
    assert fa == fb == 0 and np.array_equal(a, b)


def test_split_straight_line_lu_equals_the_table_form(monkeypatch):
    """Models beyond STRAIGHT_LINE_MAX_TERMS Crout terms get the straight-line factorization
    and solve split into -O1 translation units of about LU_PART_TERMS terms
    (sparse.c_straight_line).  Forced here on the 5-link chain (threshold 100, parts of 400
    terms, so several units of each): the same L, U and solution bits as the table form, the
    same pivot failures, and the same symplectic trajectory as a library with the inline form."""
    from test_core_c import spatial_chain
    from sioc.compiled import sparse
    ref = compile_model(spatial_chain(5))
    monkeypatch.setattr(sparse, "STRAIGHT_LINE_MAX_TERMS", 100)
    monkeypatch.setattr(sparse, "LU_PART_TERMS", 400)
    cm = compile_model(spatial_chain(5))
    lib = cm.library("midpoint")
    units = list(lib.lib.sioc_generated_units)
    assert sum(u.startswith("sioc_lu_f") for u in units) >= 3 and sum(u.startswith("sioc_lu_s") for u in units) >= 2
    _assert_same_lu_as_inline(cm, ref, straight_line=True)


@pytest.mark.parametrize("short", [True, False])
def test_table_form_lu_equals_the_inline_form(monkeypatch, short):
    """Models beyond SPLIT_MAX_TERMS Crout terms get the table form of the factorization and
    solve, its terms as interleaved 16-bit index pairs where L and U have at most
    CT16_MAX_NNZ nonzeros each, else 32-bit pairs.  Forced here on the 5-link chain
    (thresholds 100): the generator emits the tables for every build and the index width
    asked for, the factors equal the table form's bits, the pivot failures are the same, and
    the symplectic trajectory is the one of the library with the inline straight-line form."""
    from test_core_c import spatial_chain
    from sioc.compiled import sparse
    ref = compile_model(spatial_chain(5))
    monkeypatch.setattr(sparse, "STRAIGHT_LINE_MAX_TERMS", 100)
    monkeypatch.setattr(sparse, "SPLIT_MAX_TERMS", 100)
    monkeypatch.setattr(sparse, "HEAD_MAX_TERMS", 0)
    if not short:
        monkeypatch.setattr(sparse, "CT16_MAX_NNZ", 0)
    cm = compile_model(spatial_chain(5))
    lib = cm.library("midpoint")
    assert not any(u.startswith("sioc_lu_") for u in lib.lib.sioc_generated_units)
    sym = lib.lib.sioc_symbolic
    text = sparse.c_tables(sparse.SparsePattern(sym.nx, *lib.jacobian_pattern), sym, {})
    assert "SIOC_FACTOR_GEN_COLS" not in text and "SIOC_DIAGNOSTICS" not in text
    assert ("static const unsigned short sioc_ct[" in text) == short
    assert ("static const int sioc_ct[" in text) != short
    _assert_same_lu_as_inline(cm, ref, straight_line=False, form="tables")


def test_straight_line_head_then_table_form_equals_the_inline_form(monkeypatch):
    """Models beyond SPLIT_MAX_TERMS get the straight-line code for their leading columns up
    to HEAD_MAX_TERMS Crout terms (split units, sparse.straight_line_columns) and the table
    form from the next column on.  Forced on the 5-link chain (thresholds 100, a head of half
    its terms in parts of 200): the head ends inside the factorization, its units are built, and
    the factors, the pivot failures and the trajectory are those of the other forms."""
    from test_core_c import spatial_chain
    from sioc.compiled import sparse
    ref = compile_model(spatial_chain(5))
    total = int(sparse.crout_terms(ref.library("midpoint").lib.sioc_symbolic).terms)
    monkeypatch.setattr(sparse, "STRAIGHT_LINE_MAX_TERMS", 100)
    monkeypatch.setattr(sparse, "SPLIT_MAX_TERMS", 100)
    monkeypatch.setattr(sparse, "HEAD_MAX_TERMS", total // 2)
    monkeypatch.setattr(sparse, "LU_PART_TERMS", 200)
    cm = compile_model(spatial_chain(5))
    lib = cm.library("midpoint")
    sym = lib.lib.sioc_symbolic
    cols, split = sparse.straight_line_columns(sym, sparse.crout_terms(sym))
    assert 0 < cols < sym.nx and split
    units = list(lib.lib.sioc_generated_units)
    assert sum(u.startswith("sioc_lu_f") for u in units) >= 2 and not any(u.startswith("sioc_lu_s") for u in units)
    _assert_same_lu_as_inline(cm, ref, straight_line=False, form="head+tables")


def test_small_models_emit_the_table_form_for_the_diagnostics_build_only():
    """Where the straight-line form covers the whole LU (every model up to SPLIT_MAX_TERMS
    Crout terms) the term tables are emitted inside #ifdef SIOC_DIAGNOSTICS: a user's library
    has one form of the LU, the diagnostics build both for their comparison."""
    from test_core_c import spatial_chain
    from sioc.compiled import sparse
    lib = compile_model(spatial_chain(3)).library("midpoint")
    sym = lib.lib.sioc_symbolic
    text = sparse.c_tables(sparse.SparsePattern(sym.nx, *lib.jacobian_pattern), sym, {})
    assert "SIOC_SOLVE_GEN" in text and f"SIOC_FACTOR_GEN_COLS {sym.nx}\n" in text
    head, _, rest = text.partition("#ifdef SIOC_DIAGNOSTICS\n")
    assert "sioc_ct[" not in head and "sioc_ct[" in rest and rest.endswith("#endif\n")
