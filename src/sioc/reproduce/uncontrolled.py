"""The uncontrolled serial arm (a chaotic double pendulum): energy and constraint drift."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..compiled import compile_model
from ..errors import OptionsError
from ..integrators import StepOptions, simulate
from ..results import atomic_write_text
from ..robots import serial_arm
from ..experiments.plots import plot_energy_constraints

__all__ = ["run_uncontrolled", "prepare_output_dir"]


def prepare_output_dir(out) -> Path:
    """Create the output folder ``out`` and check that files can be written there, before
    any simulation runs; an unusable path is an OptionsError naming it (not an OSError
    after the run)."""
    if out is None or str(out) == "":
        raise OptionsError("the output folder (--out) must be a non-empty path")
    out = Path(out)
    probe = out / f".sioc_write_probe.{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OptionsError(f"cannot write results to {str(out)!r}: {exc.strerror or exc}") from None
    return out


def run_uncontrolled(out: Path, *, t_final: float = 20.0, eta: float = 0.002,
                     variant: str = "midpoint", progress: bool = True) -> dict:
    """Simulate the paper's arm from q0 at rest without input; write CSV/NPZ/JSON and a figure.

    Returns a summary dict (status, max |Phi|, energy error, Newton iterations, wall time); a
    failed step ends the run early with status "failed" in the summary and the saved files.
    """
    out = prepare_output_dir(out)
    cm = compile_model(serial_arm())
    res = simulate(cm, t_final, options=StepOptions(eta=eta, variant=variant), progress=progress)
    files = res.save(out / "trajectory")
    fig = plot_energy_constraints(res, out / "energy_constraints.png")
    dE = res.energy - res.energy[0]
    summary = {"t_final_s": t_final, "eta_s": eta, "variant": variant, "steps": res.metadata["steps"],
               "status": str(res.status), "message": res.message,
               "max_abs_phi": float(res.phi_max.max()), "max_abs_energy_error_J": float(np.abs(dE).max()),
               "energy_J": float(res.energy[0]),
               "newton_iterations_median": float(np.median(res.iterations[1:])),
               "newton_iterations_max": int(res.iterations.max()),
               "wall_time_s": res.metadata["wall_time_s"],
               "initial_q_correction": res.metadata["initial_correction"]["q"],
               "files": {k: str(v) for k, v in files.items()} | {"figure": str(fig)}}
    import json
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
