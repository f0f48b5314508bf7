#!/usr/bin/env python3
"""Reference right-hand sides of a cell model, from the model authors' CellML, via myokit.

Dev-time only (offline): `pip install myokit`, fetch the CellML yourself (it is never
committed here), then e.g.

    python3 gen_reference.py /tmp/ref/TenTusscher2006Epi.cellml tt06_epi.json \
        --label tt06-epi --stim membrane.stim_amplitude

The script integrates the model (forward Euler, small dt, the CellML's own stimulus) to get
physiological states during an action potential, and at each sampled state writes every
derivative with the stimulus amplitude set to 0. The Rust tests compare their RHS to these,
state by state. Evaluation order comes from a topological sort of myokit's equations, so the
numbers are the CellML's equations evaluated in double precision by Python's math module.
"""

import argparse
import json
import math  # noqa: F401  (used by the generated code)
import os

import myokit
import myokit.formats.cellml as cellml
from myokit.formats.python import PythonExpressionWriter


def ident(qname):
    return "v_" + qname.replace(".", "__")


def build(model, stim_var, stim_value):
    """Compiles f(t, y) -> dy for the model (stimulus amplitude overridden when given)."""
    writer = PythonExpressionWriter()

    def lhs(e):
        if isinstance(e, myokit.Derivative):
            return "d_" + ident(e.var().qname())
        return ident(e.var().qname())

    writer.set_lhs_function(lhs)
    states = list(model.states())
    time = model.time()
    pending = []
    for eq in model.equations(deep=True):
        v = eq.lhs.var()
        if v is time:
            continue
        name = lhs(eq.lhs)
        if stim_var is not None and v.qname() == stim_var and not isinstance(eq.lhs, myokit.Derivative):
            code = f"{name} = {stim_value!r}"
            deps = set()
        else:
            code = f"{name} = {writer.ex(eq.rhs)}"
            deps = {lhs(r) for r in eq.rhs.references()}
        pending.append((name, code, deps))
    known = {ident(s.qname()) for s in states} | {ident(time.qname())}
    lines = []
    while pending:
        progress = False
        rest = []
        for name, code, deps in pending:
            if deps <= known:
                lines.append(code)
                known.add(name)
                progress = True
            else:
                rest.append((name, code, deps))
        if not progress:
            raise RuntimeError("cyclic equations: " + ", ".join(n for n, _, _ in rest))
        pending = rest
    body = [f"    {ident(time.qname())} = t"]
    body += [f"    {ident(s.qname())} = y[{i}]" for i, s in enumerate(states)]
    body += ["    " + line for line in lines]
    body.append("    return [" + ", ".join("d_" + ident(s.qname()) for s in states) + "]")
    src = "def f(t, y):\n" + "\n".join(body) + "\n"
    scope = {"math": math}
    exec(compile(src, "<model>", "exec"), scope)
    return scope["f"], [s.qname() for s in states]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cellml")
    ap.add_argument("out")
    ap.add_argument("--label", required=True)
    ap.add_argument("--stim", required=True, help="qname of the stimulus amplitude variable")
    ap.add_argument("--set", action="append", default=[], help="comp.var=value constant override")
    ap.add_argument("--dt", type=float, default=0.002)
    ap.add_argument("--t0", type=float, default=0.0, help="time of the first sample (stimulus onset)")
    ap.add_argument(
        "--offsets", default="0,0.5,1.5,3,10,50,150,250,350,600",
        help="sample times after t0 (ms)",
    )
    args = ap.parse_args()

    model = cellml.CellMLImporter().model(args.cellml)
    for item in args.set:
        qname, value = item.split("=")
        model.get(qname).set_rhs(float(value))
    f_stim, names = build(model, None, None)
    f_ref, _ = build(model, args.stim, 0.0)

    y = model.initial_values(as_floats=True)
    offsets = sorted(float(x) for x in args.offsets.split(","))
    t = 0.0
    samples = []
    for off in offsets:
        target = args.t0 + off
        n = int(round((target - t) / args.dt))
        for _ in range(n):
            d = f_stim(t, y)
            y = [a + args.dt * b for a, b in zip(y, d)]
            t += args.dt
        samples.append({"t_ms": t, "state": list(y), "derivatives": f_ref(t, y)})

    out = {
        "label": args.label,
        "source": os.path.basename(args.cellml),
        "generator": f"gen_reference.py (myokit {myokit.__version__}), Euler dt {args.dt} ms",
        "overrides": args.set,
        "state_names": names,
        "samples": samples,
    }
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
