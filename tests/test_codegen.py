"""Generated model code in translation units (issue 11, sioc.compiled.codegen): the Newton
residual in blocks of bodies, sparse A / W / dy/dq scattered into dense arrays, and the posture
copy of a model sharing the base's step code.  Checked against CasADi's own evaluation of the
same functions (its virtual machine, no generated C) and against the one-function code."""
from __future__ import annotations

import numpy as np
import pytest

from sioc.compiled import codegen, compile_model, consistent_initial_state, functions
from sioc.controllers.ioc import IOCOptions, SymplecticIOC, with_posture_outputs
from sioc.errors import ModelError
from sioc.integrators import StepOptions
from sioc.integrators.symplectic import SymplecticStepper
from sioc.model import PointOutput
from sioc.robots import spatial_chain

ETA = 0.002


def _compiled(k, target, monkeypatch):
    monkeypatch.setattr(codegen, "NEWTON_UNIT_JNZ", target)
    cm = compile_model(spatial_chain(k))
    cm.library("midpoint")
    return cm


#: the module compiles chains up to 16 links (~40 s on the slow VM); CI runs it in make test-slow
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def chains():
    """chain5 generated as one Newton function and as blocks of about 150 nonzeros of J,
    every unit at the same -O level (so that the blocks are the only difference)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(functions, "GEN_SMALL_UNIT_LINES", 0)
    try:
        single = _compiled(5, 10 ** 9, mp)
        blocked = _compiled(5, 150, mp)
    finally:
        mp.undo()
    return single, blocked


def _point(cm, seed=4):
    rng = np.random.default_rng(seed)
    s0 = consistent_initial_state(cm)
    q = s0.q + 0.02 * rng.standard_normal(cm.sizes.n)
    p = s0.p + 0.02 * rng.standard_normal(cm.sizes.n)
    x = np.concatenate([q + 0.003 * rng.standard_normal(cm.sizes.n), 0.2 * rng.standard_normal(cm.sizes.s)])
    return q, p, x


def _rel(a, b):
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


def test_blocks_partition_the_columns_at_body_boundaries(chains):
    _, cm = chains
    lib = cm.library("midpoint")
    assert lib.lib.sioc_newton_blocks >= 4
    res = cm.step_residual("midpoint")
    import casadi as cs
    Jsp = cs.sparsify(res(*res.sx_in())[1]).sparsity()
    cp, rows = np.asarray(Jsp.colind()), np.asarray(Jsp.row())
    n = cm.sizes.n
    blocks = codegen.column_blocks(cp, rows, n, 150)
    cols = np.concatenate(blocks)
    assert sorted(cols.tolist()) == list(range(n + cm.sizes.s))          # each column once
    owner = {}
    for b, blk in enumerate(blocks):
        for c in blk[blk < n]:
            owner.setdefault(int(c) // 7, set()).add(b)
    assert all(len(v) == 1 for v in owner.values())                      # a body is never split
    nnz = [int(sum(cp[c + 1] - cp[c] for c in blk)) for blk in blocks]
    assert max(nnz) < 3 * 150 and len(blocks) == lib.lib.sioc_newton_blocks


def test_blocked_newton_equals_casadi(chains):
    for cm in chains:
        lib = cm.library("midpoint")
        ws = lib.workspace()
        q, p, x = _point(cm)
        F, J = lib.eval_newton(ws, q, p, x, 0.1, ETA)
        Fc, Jc, _ = cm.step_residual("midpoint")(q, p, x, 0.1, ETA, np.zeros(0), np.zeros(0))
        assert _rel(F, np.array(Fc).ravel()) < 1e-12
        assert _rel(J, np.array(Jc)) < 1e-12


def test_scattered_inputs_and_outputs_equal_casadi(chains):
    _, cm = chains
    lib = cm.library("midpoint")
    ws = lib.workspace()
    q, _, _ = _point(cm, 9)
    A, W = lib.eval_inputs(ws, q)
    y, Yq = lib.eval_output(ws, q)
    # gcc may contract a*b+c into FMAs (-march=native): last-bit differences from CasADi's VM
    Ac = np.array(cm.input_matrix(q))
    assert _rel(A, Ac) < 1e-14 and np.array_equal(A == 0, Ac == 0)     # zeros cleared, not left
    assert W.shape == (cm.sizes.n, 0)
    Yc = np.array(cm.output_jacobian(q))
    assert _rel(y, np.array(cm.output(q)).ravel()) < 1e-14
    assert _rel(Yq, Yc) < 1e-14 and np.array_equal(Yq == 0, Yc == 0)
    lib.eval_output(ws, q + 1.0)                 # stale values are overwritten, zeros cleared
    y2, Yq2 = lib.eval_output(ws, q)
    assert np.array_equal(y2, y) and np.array_equal(Yq2, Yq)


def test_blocked_steps_equal_single_function_steps(chains):
    traj = []
    for cm in chains:
        st = SymplecticStepper(cm, StepOptions(eta=ETA, eps=1e-10))
        s0 = consistent_initial_state(cm)
        q, p, lam = s0.q.copy(), s0.p.copy(), s0.lam.copy()
        u = 0.3 * np.sin(np.arange(cm.sizes.m))
        out = []
        for k in range(40):
            r = st.step(q, p, lam, ETA * k, u=u)
            q, p, lam = r.q, r.p, r.lam
            out.append(np.concatenate([q, p]))
        traj.append(np.array(out))
    assert np.array_equal(traj[1], traj[0])      # same expressions, same operations: bit-identical


def test_posture_copy_shares_the_step_code(chains):
    single, _ = chains
    y0 = np.asarray(single.output(single.model.q0()), dtype=float).ravel()
    ctrl = SymplecticIOC(single, lambda t: y0, IOCOptions(eta=ETA))
    post = ctrl.model
    assert post is not single and post._base is single and post.sizes.r == single.sizes.r + 5
    # nothing of the step regenerated: the copy holds its library and the text of its
    # post-processing unit (its own output function); the KKT pattern and pivot analysis of that
    # unit, like the step code, are the base model's
    assert set(post._libs) == {("lib", "midpoint"), ("post_code",)}
    assert post._libs[("lib", "midpoint")] is post.library("midpoint")
    assert ("post_kkt",) in single._libs and ("post_kkt",) not in post._libs
    assert single._libs[("step_code", "midpoint")] is not None
    a, b = single.library("midpoint"), post.library("midpoint")
    wa, wb = a.workspace(), b.workspace()
    q, p, x = _point(single)
    Fa, Ja = a.eval_newton(wa, q, p, x, 0.0, ETA)
    Fb, Jb = b.eval_newton(wb, q, p, x, 0.0, ETA)
    assert np.array_equal(Fa, Fb) and np.array_equal(Ja, Jb)
    yb, Yb = b.eval_output(wb, q)
    assert _rel(yb, np.array(post.output(q)).ravel()) < 1e-14
    assert _rel(Yb, np.array(post.output_jacobian(q))) < 1e-14
    assert _rel(yb[:3], a.eval_output(wa, q)[0]) < 1e-14     # the user's outputs come first


def test_base_must_differ_only_by_appended_outputs(chains):
    single, _ = chains
    other = spatial_chain(5)                     # equal, but other objects
    with pytest.raises(ModelError, match="joints differ|bodies differ"):
        compile_model(with_posture_outputs(other), base=single)
    fewer = with_posture_outputs(single.model)
    fewer.outputs.clear()
    fewer.add_output(PointOutput("tip2", "l0", (0.0, 0.0, 0.0)))
    with pytest.raises(ModelError, match="outputs do not come first"):
        compile_model(fewer, base=single)
    with pytest.raises(ModelError, match="base must be a CompiledModel"):
        compile_model(spatial_chain(2), base="chain")
