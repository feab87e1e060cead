"""``vprfuse experiment 1|2``: the paper's Experiment 1 (goal-zone missions) or 2 (HoQ) on test sets."""

from __future__ import annotations

import argparse
from pathlib import Path

from vprfuse.app.commands import common
from vprfuse.app.parser import tolerance_type
from vprfuse.errors import VprfuseError


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run the paper's Experiment 1 or 2 on the ``--set`` test sets and print (and write) its tables; 0."""
    from vprfuse.app.outputs import atomic_output_dir, write_json
    from vprfuse.fusion.evaluation import experiments as ex
    from vprfuse.fusion.evaluation.metrics import unscorable_reason

    if args.out:
        common.check_out_dir(args)
    sets = {}
    for i, (ref, qry, tol) in enumerate(args.set):
        try:
            tol_m = tolerance_type(tol)
        except argparse.ArgumentTypeError as exc:
            raise VprfuseError(f"--set {ref} {qry} {tol}: TOL must be a tolerance in metres ({exc})") from None
        name = f"set{i + 1}:{Path(qry).stem}"
        reference, query = common.load_pair(ref, qry, args)
        reason = unscorable_reason(query.odometer_m, query.gt_xyyaw is not None)
        if reason:  # the experiments score every query against its ground truth
            raise VprfuseError(f"--set {ref} {qry} {tol}: {reason}")
        sets[name] = ex.ExperimentSet(reference, query, tol_m)
    gates = common.monitors(args)
    methods = gates
    if args.number == 1:
        missions = ex.experiment_1(sets, methods, iterations=args.iterations, seed=args.seed)
        tables = {
            "table_I": ex.exp1_table(missions, by="aggregate"),
            "by_length": ex.exp1_table(missions, by="length"),
        }
    else:
        hoq = ex.experiment_2(sets, methods)
        tables = {
            "tables_II_III": ex.exp2_table(hoq, which="both", by="aggregate"),
            "by_set": ex.exp2_table(hoq, which="both", by="set"),
        }
    text = "\n\n".join(f"### {k}\n\n{ex.format_markdown(v)}" for k, v in tables.items())
    if args.out:  # written before printing, so that a closed stdout cannot cost the tables
        with atomic_output_dir(args.out, force=args.force, inputs=common.input_paths(args)) as tmp:
            write_json(tmp / "tables.json", tables)
            (tmp / "tables.md").write_text(text + "\n")
    print(text)
    if args.out:
        print(f"\nwrote {args.out}/tables.json, tables.md")
    return 0
