"""F and J (eqs 30, 34) from shared per-shape code (issue 11).

Large models evaluate the Newton residual as a loop over its pieces (one per body, one per
owner of constraint rows: :meth:`CompiledModel.step_pieces`), each piece calling the one
generated function of its shape with its own constants
(:func:`sioc.compiled.codegen.generate_step_code`).  Checked here, forced onto small models
(``SHARED_MIN_JNZ = 0``): the pieces sum to the straight-line residual, the shared C code
gives the CasADi F and J (to a few units in the last place), and trajectories (symplectic step, IOC closed loop) equal those of
the straight-line code to 1e-12."""
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from sioc.compiled import compile_model, functions  # noqa: E402
from sioc.robots import serial_arm  # noqa: E402
from sioc.testing import all_joints_model, random_model_state  # noqa: E402


def _models():
    from test_core_c import spatial_chain
    from test_redundant import four_bar
    return {"chain5": lambda: spatial_chain(5), "four_bar": four_bar, "all_joints": all_joints_model,
            "arm_abs_damped": lambda: serial_arm(actuation="absolute", joint_damping=0.3)}


def _library(cm, variant, shared: bool):
    """cm's library of ``variant``, generated with shared code forced on (or off)."""
    keep = functions.SHARED_MIN_JNZ
    functions.SHARED_MIN_JNZ = 0 if shared else 10 ** 12
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return cm.library(variant)                 # generated under this threshold
    finally:
        functions.SHARED_MIN_JNZ = keep


def _compile(name, shared: bool, variants=("midpoint",)):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cm = compile_model(_models()[name]())
    for variant in variants:
        _library(cm, variant, shared)
    return cm


#: (model, variant) pairs the shared code is checked on: all_joints (every joint kind, a point
#: force, a damping, a disturbance, a rheonomic custom constraint) in both scheme variants
#: the closed four-bar (dropped redundant rows) costs one more cold compile: in the slow suite
SLOW = pytest.mark.slow
#: all_joints with midpoint: 39 s of a cold default suite (CI, 2026-12-24), so in the slow suite;
#: the default suite keeps every joint kind in the start variant and the chain in midpoint
CASES = [("chain5", "midpoint"), pytest.param("four_bar", "midpoint", marks=SLOW),
         pytest.param("all_joints", "midpoint", marks=SLOW), ("all_joints", "start")]


class _Lazy(dict):
    """Compiled on first use (a test of the default suite never compiles the slow ones)."""

    def __init__(self, shared: bool, variants: dict):
        super().__init__()
        self._shared, self._variants = shared, variants

    def __missing__(self, name):
        self[name] = _compile(name, self._shared, self._variants.get(name, ("midpoint",)))
        return self[name]


@pytest.fixture(scope="module")
def shared():
    return _Lazy(True, {"all_joints": ("start",)})     # its midpoint library: slow suite


@pytest.fixture(scope="module")
def straight():
    return _Lazy(False, {})


def _inputs(cm, rng, t=0.37, eta=0.01):
    q, qdot = random_model_state(cm, rng, t=t, scale=0.2)
    n, s, d, nf = cm.sizes.n, cm.sizes.s, cm.sizes.d, cm.sizes.nf
    pk = np.asarray(cm.mass_matrix(q)) @ qdot + 0.05 * rng.standard_normal(n)
    x = np.concatenate([q + eta * qdot + 1e-3 * rng.standard_normal(n), 5 * rng.standard_normal(s)])
    return q, pk, x, t, eta, rng.standard_normal(d), rng.standard_normal(3 * nf)


@pytest.mark.parametrize("variant", ["midpoint", "start"])
@pytest.mark.parametrize("name", ["chain5", "four_bar", "all_joints", "arm_abs_damped"])
def test_pieces_sum_to_the_residual(name, variant):
    import casadi as cs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cm = compile_model(_models()[name]())
    res = cm.step_residual(variant)
    sx_in = res.sx_in()
    pieces = cm.step_pieces(variant, sx_in)
    nb = len(cm.model.bodies)
    owners = {row.owner for row in cm.constraint_rows()}
    assert len(pieces) == nb + len(owners)
    total = cs.SX.zeros(cm.sizes.n + cm.sizes.s, 1)
    for rows, expr in pieces:
        total[rows] += expr
    args = _inputs(cm, np.random.default_rng(5))
    got = np.asarray(cs.Function("sum", sx_in, [total])(*args)).ravel()
    ref = np.asarray(res(*args)[0]).ravel()
    # the same terms summed in another order (measured: <= 1.2e-16 of max |F|)
    assert np.abs(got - ref).max() <= 1e-15 * np.abs(ref).max()


@pytest.mark.parametrize("name, variant", CASES)
def test_shared_code_matches_casadi(shared, name, variant):
    """The shared C code: F and J to 2e-15 of their largest entries (sums of the same terms
    in another order; measured <= 4.4e-16 and 1.4e-16), on the pattern the LU is built on."""
    cm = shared[name]
    lib = _library(cm, variant, shared=True)
    shapes, pieces = lib.lib.sioc_newton_shapes
    assert pieces == len(cm.model.bodies) + len({row.owner for row in cm.constraint_rows()})
    assert 0 < shapes <= pieces
    rng = np.random.default_rng(11)
    ws = lib.workspace()
    for _ in range(3):
        args = _inputs(cm, rng)
        F_ref, J_ref, _ = (np.asarray(a) for a in cm.step_residual(variant)(*args))
        F_c, J_c = lib.eval_newton(ws, *args)
        assert np.abs(F_c - F_ref.ravel()).max() <= 2e-15 * np.abs(F_ref).max()
        assert np.abs(J_c - J_ref).max() <= 2e-15 * np.abs(J_ref).max()
        _, Jsp = lib.eval_newton_sparse(ws, *args)
        assert np.array_equal(Jsp.toarray(), J_c)
        # the constraint rows, shared per owner too (sioc_gen_phi); the momentum is checked
        # by the trajectory tests below (p_{k+1})
        q1, t1 = args[2][:cm.sizes.n], args[3] + args[4]
        phi = np.abs(np.asarray(cm.constraints(q1, t1))).max()
        assert abs(lib.phi_max(ws, q1, t1) - phi) <= 1e-15 * max(1.0, phi)
        # the outputs, shared per output object (sioc_gen_output)
        y, Yq = lib.eval_output(ws, q1)
        y_ref, Yq_ref = np.asarray(cm.output(q1)).ravel(), np.asarray(cm.output_jacobian(q1))
        assert np.abs(y - y_ref).max() <= 1e-15 * max(1.0, np.abs(y_ref).max())
        assert np.abs(Yq - Yq_ref).max() <= 1e-15 * max(1.0, np.abs(Yq_ref).max())
    assert set(lib.lib.sioc_shared_functions) == {"sioc_gen_newton", "sioc_gen_momentum", "sioc_gen_phi",
                                                  "sioc_gen_output_nz"}


def test_identical_links_share_one_function(shared):
    """The 5-link chain's 15 pieces (5 links, 5 normalizations, 5 revolute joints) come from
    a handful of shapes: the links are one shape, the normalizations another."""
    shapes, pieces = shared["chain5"].library("midpoint").lib.sioc_newton_shapes
    assert pieces == 15 and shapes <= 6


@pytest.mark.parametrize("name", ["chain5", pytest.param("four_bar", marks=SLOW)])
def test_shared_code_trajectories_equal_straight_line(shared, straight, name):
    from test_sparse_solve import _assert_same_trajectory, _run_stepper
    a, fa = _run_stepper(shared[name], "sparse")
    b, fb = _run_stepper(straight[name], "sparse")
    n = shared[name].sizes.n
    assert fa == 0 and fb == 0
    _assert_same_trajectory(a[:, :n], b[:, :n], a[:, n:], b[:, n:])
    assert np.abs(a[-1, :n] - a[0, :n]).max() > 1e-6


def test_shared_code_ioc_closed_loop_equals_straight_line(shared, straight):
    """Same comparison as the sparse-vs-dense IOC test (test_sparse_solve): the states to
    1e-12 over the loop, the high-gain input to 1e-12 over the first 10 steps."""
    from test_sparse_solve import _ioc_run
    a, fa = _ioc_run(shared["chain5"], "sparse")
    b, fb = _ioc_run(straight["chain5"], "sparse")
    m = shared["chain5"].sizes.m
    # the controller's model with its posture outputs (joint angles) shares the outputs too
    from sioc.compiled import compile_model as cmodel
    from sioc.controllers.ioc import with_posture_outputs
    posture = cmodel(with_posture_outputs(shared["chain5"].model), base=shared["chain5"])
    assert "sioc_gen_output_nz" in posture.library("midpoint").lib.sioc_shared_functions
    assert fa == 0 and fb == 0
    assert np.abs(a[:, m:] - b[:, m:]).max() <= 1e-12 * max(1.0, np.abs(b[:, m:]).max())
    assert np.abs(a[:10, :m] - b[:10, :m]).max() <= 1e-12 * max(1.0, np.abs(b[:, :m]).max())


def test_parametric_replay_is_exact_and_takes_other_constants():
    """The replay of a piece with its constants as an input equals the piece to the bit, and
    with another piece's constants (same operations) equals that piece."""
    import casadi as cs
    from sioc.compiled import codegen
    z = cs.SX.sym("z", 3)

    def piece(a, b):
        e = cs.vertcat(cs.sin(a * z[0]) + z[1] * z[2] / b, cs.sqrt(z[2] ** 2 + a) - b * cs.cos(z[0]))
        return cs.Function("p", [z], [e, cs.jacobian(e, z).nz[:]], {"cse": True})

    f1, f2 = piece(0.7, 1.9), piece(1.3, -2.2)
    sig1, c1 = codegen._signature(f1)
    sig2, c2 = codegen._signature(f2)
    assert sig1 == sig2 and c1 != c2
    pf = codegen._parametric(f1, len(c1), "pf", {"cse": True})
    zv = np.array([0.3, -1.1, 2.4])
    for f, c in ((f1, c1), (f2, c2)):
        for a, b in zip(f.call([zv]), pf.call([zv, c])):
            assert np.array_equal(np.asarray(a), np.asarray(b))


def test_a_piece_that_cannot_be_replayed_falls_back_to_straight_line_code(monkeypatch):
    """No parametric replay (``_parametric`` returns None): sioc_gen_newton is generated as
    before, on the straight-line J's pattern."""
    import casadi as cs
    from sioc.compiled import codegen
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cm = compile_model(_models()["chain5"]())
    res = cm.step_residual("midpoint")
    sx_in = res.sx_in()
    F, J, p1 = res(*sx_in)
    Jsp = cs.sparsify(J)
    q, t = cs.SX.sym("q", cm.sizes.n), cs.SX.sym("t")
    args = (sx_in, F, Jsp, p1, q, t, cm.input_matrix(q), cm.disturbance_matrix(q), cm.constraints(q, t))
    shared = codegen.generate_step_code(*args, pieces={"newton": cm.step_pieces("midpoint", sx_in)})
    assert shared.newton_shapes > 0 and "gen_newton.c" in shared.units
    monkeypatch.setattr(codegen, "_parametric", lambda *a, **k: None)
    plain = codegen.generate_step_code(*args, pieces={"newton": cm.step_pieces("midpoint", sx_in)})
    assert plain.newton_shapes == 0 and plain.shared == {}
    assert plain.jacobian == Jsp.sparsity()
