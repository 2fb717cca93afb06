"""Cost of the aero table layer and of the model built on it: JSBSim's table interpolants vs
the NN surrogate, the committed artefact beside the previous one (from git history).

Measured side by side, interleaved (so the machine's load hits all variants alike):

1. the table layer ``targs -> tvals`` (all 35 tables): SX instructions and tanh of the forward
   pass and of its Jacobian w.r.t. the 5 table arguments; generated C (CasADi codegen,
   ``gcc -O3``, ``ca.external``) of forward and forward+Jacobian at 64 points;
2. the model: ``f(x, u)`` and its Jacobian, and one RK4 interval (``aircraft.model.rk4_step``,
   what the NMPC's multiple shooting linearises every interval) and its Jacobian w.r.t.
   (x, u): SX instructions; SX VM and generated C at 64 points.

Per point, median and worst over ``--reps`` calls of 64 points. The previous artefact is the
newest committed one in the former format (one network per table); its code is taken from the
same commit, so it is evaluated as it was.

Run: ``PYTHONPATH=. python bench/bench_model.py [--reps 300] [--no-codegen] [--old-rev REV]``
Results (numbers, the command, versions) go to bench/results/model.{json,md} (git-ignored).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import casadi as ca
import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from aircraft import aero, model  # noqa: E402
from surrogates import dataset, export  # noqa: E402

N_POINTS = 64


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True,
                          text=True).stdout


def old_tables_function(d: aero.AeroDefinition, rev: str | None, work: Path):
    """(table-layer Function, revision) of the newest artefact committed in the former format
    (its card has no "nets"), built by that commit's own export code; None if there is none."""
    revs = [rev] if rev else _git("log", "--format=%H", "--", "surrogates/f16_aero.json").split()
    for r in revs:
        card = json.loads(_git("show", f"{r}:surrogates/f16_aero.json"))
        if "nets" in card:
            continue
        blob = subprocess.run(["git", "show", f"{r}:surrogates/f16_aero.npz"], cwd=REPO,
                              check=True, capture_output=True).stdout
        (work / "old_aero.npz").write_bytes(blob)
        (work / "old_aero.json").write_text(json.dumps(card))
        (work / "old_export.py").write_text(_git("show", f"{r}:surrogates/export.py"))
        spec = importlib.util.spec_from_file_location("old_export", work / "old_export.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules["old_export"] = mod  # dataclasses look their module up there
        spec.loader.exec_module(mod)
        s = mod.load(work / "old_aero.npz")
        return (lambda sym, mod=mod, s=s: mod.surrogate_tables_function(d, s, sym)), r[:9]
    return None, None


def _codegen(f: ca.Function, workdir: Path) -> ca.Function | None:
    """``f`` compiled with the system C compiler (-O3) and loaded back; None without one."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return None
    src = Path(f.generate(f"{f.name()}.c", {"with_header": False}))
    dst = workdir / src.name
    shutil.move(str(src), dst)
    so = workdir / f"{f.name()}.so"
    subprocess.run([cc, "-O3", "-fPIC", "-shared", str(dst), "-o", str(so)], check=True)
    return ca.external(f.name(), str(so))


def _n_tanh(f: ca.Function) -> int:
    return sum(1 for k in range(f.n_instructions()) if f.instruction_id(k) == ca.OP_TANH)


def table_layer(name: str, tf: ca.Function) -> dict[str, ca.Function]:
    """forward and forward+Jacobian of a table layer (SX)."""
    x = ca.SX.sym("targs", tf.size1_in(0))
    y = tf(x)
    name_c = name.replace("-", "_")
    return {f"{name} tables f": ca.Function(f"t_{name_c}", [x], [y]),
            f"{name} tables f+J": ca.Function(f"tj_{name_c}", [x], [y, ca.jacobian(y, x)])}


def model_functions(name: str, tf_sx, tf_mx) -> dict[str, ca.Function]:
    """f and its Jacobian w.r.t. (x, u) (SX and MX), and one RK4 interval and its Jacobian."""
    out = {}
    name_c = name.replace("-", "_")
    for sym, tf in ((ca.SX, tf_sx), (ca.MX, tf_mx)):
        kind = sym.__name__
        m = model.build_model(tables_fn=tf, sym=sym)
        x, u = sym.sym("x", 11), sym.sym("u", 4)
        f = m.f(x, u)
        out[f"{name} {kind} f"] = ca.Function(f"f_{name_c}_{kind}", [x, u], [f])
        out[f"{name} {kind} jac"] = ca.Function(f"j_{name_c}_{kind}", [x, u],
                                                [ca.jacobian(f, ca.vertcat(x, u))])
        if sym is ca.SX:
            step = model.rk4_step(m, 0.01)
            xn = step(x, u)
            out[f"{name} SX rk4"] = ca.Function(f"r_{name_c}", [x, u], [xn])
            out[f"{name} SX rk4 jac"] = ca.Function(f"rj_{name_c}", [x, u],
                                                    [xn, ca.jacobian(xn, ca.vertcat(x, u))])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--no-codegen", action="store_true")
    ap.add_argument("--artefact", type=Path, default=export.DEFAULT_ARTEFACT)
    ap.add_argument("--old-rev", default=None, help="git revision of the previous artefact")
    a = ap.parse_args(argv)

    d = aero.parse_aero()
    work = Path(tempfile.mkdtemp(prefix="viper_bench_model_"))
    s = export.load(a.artefact)
    variants = {"interp": (None, None),
                "nn": (lambda sym: export.surrogate_tables_function(d, s, sym), None)}
    old, old_rev = old_tables_function(d, a.old_rev, work)
    if old is not None:
        variants = {"interp": variants["interp"], "nn-old": (old, old_rev), "nn": variants["nn"]}
    layer, funcs = {}, {}
    for v, (build, _) in variants.items():
        tf = aero.build_table_function(d) if build is None else build(ca.SX)
        layer.update(table_layer(v, tf))
        funcs.update(model_functions(v, None if build is None else tf,
                                     None if build is None else build(ca.MX)))
    counts = {k: {"sx_instructions": f.n_instructions(), "tanh": _n_tanh(f)}
              for k, f in {**layer, **funcs}.items() if " MX " not in k}

    timed: dict[str, ca.Function] = {}
    if not a.no_codegen:
        for k, f in layer.items():
            g = _codegen(f.map(N_POINTS), work)
            if g is not None:
                timed[f"{k} C"] = g
    for k, f in funcs.items():
        timed[k] = f.map(N_POINTS)
        if not a.no_codegen and " SX " in k:
            g = _codegen(f.map(N_POINTS), work)
            if g is not None:
                timed[k.replace(" SX ", " C ")] = g

    env = dataset.envelope(d)
    lo = np.array([env[k][0] for k in d.table_args])
    hi = np.array([env[k][1] for k in d.table_args])
    rng = np.random.default_rng(0)
    targs = (lo + rng.uniform(size=(N_POINTS, len(lo))) * (hi - lo)).T.copy()
    m = model.build_model()
    t = model.trim(m, 500.0, 20000.0)
    xs = t.x + rng.normal(0, 1, (N_POINTS, 11)) * np.r_[20, 0.05, 0.02, 0.1, 0.05, 0.1, 0.1,
                                                        0.05, 0.05, 200, 2]
    us = t.u + rng.normal(0, 1, (N_POINTS, 4)) * np.r_[0.05, 0.02, 0.02, 0.02]
    xb, ub = xs.T.copy(), us.T.copy()
    times: dict[str, list[float]] = {k: [] for k in timed}
    for _ in range(a.reps):  # interleaved; numbers per point
        for k, f in timed.items():
            args = (targs,) if " tables " in k else (xb, ub)
            t0 = time.perf_counter()
            f(*args)
            times[k].append((time.perf_counter() - t0) / N_POINTS * 1e6)
    stats = {k: {"median_us": float(np.median(v)), "worst_us": float(np.max(v))}
             for k, v in times.items()}

    lines = [f"# bench_model ({N_POINTS} points a call, {a.reps} calls, per point)", ""]
    if old_rev:
        lines.append(f"nn-old: the artefact of {old_rev} (one network per table); nn: {a.artefact}")
    lines += ["", "| function | SX instr interp | nn-old | nn | tanh nn-old | nn |",
              "|---|---|---|---|---|---|"]
    keys = sorted({k.split(" ", 1)[1] for k in counts})
    for k in keys:
        row = [counts.get(f"{v} {k}", {}) for v in ("interp", "nn-old", "nn")]
        lines.append(f"| {k} | " + " | ".join(str(r.get("sx_instructions", "-")) for r in row)
                     + f" | {row[1].get('tanh', '-')} | {row[2].get('tanh', '-')} |")
    lines += ["", "| timed | interp median / worst us | nn-old | nn | nn / interp | "
              "nn-old / nn |", "|---|---|---|---|---|---|"]
    for k in sorted({k.split(" ", 1)[1] for k in stats}):
        row = [stats.get(f"{v} {k}") for v in ("interp", "nn-old", "nn")]
        cell = [f"{r['median_us']:.2f} / {r['worst_us']:.1f}" if r else "-" for r in row]
        ratio = f"{row[2]['median_us'] / row[0]['median_us']:.2f}" if row[0] and row[2] else "-"
        gain = f"{row[1]['median_us'] / row[2]['median_us']:.2f}" if row[1] and row[2] else "-"
        lines.append(f"| {k} | " + " | ".join(cell) + f" | {ratio} | {gain} |")
    text = "\n".join(lines)
    print(text)
    out = REPO / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    meta = {"command": "PYTHONPATH=. python bench/bench_model.py "
            + " ".join(argv if argv is not None else sys.argv[1:]),
            "when": datetime.now(UTC).isoformat(timespec="seconds"),
            "casadi": ca.__version__, "python": platform.python_version(),
            "machine": platform.machine(), "cpus": os.cpu_count(),
            "load_avg_1min": os.getloadavg()[0], "old_rev": old_rev}
    (out / "model.json").write_text(json.dumps({"meta": meta, "counts": counts,
                                                "times": stats}, indent=1))
    (out / "model.md").write_text(f"`{meta['command']}` ({meta['when']}, load "
                                  f"{meta['load_avg_1min']:.1f})\n\n{text}\n")
    print(f"wrote {out / 'model.json'} and {out / 'model.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
