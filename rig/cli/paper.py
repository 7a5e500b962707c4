"""``dip-rig paper``: the paper's Table II reproduced on its set-up and on the rig, with
figures, baselines and delay limits, written to a report folder."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from rig.cli.args import LOG_DIR


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("paper", help="reproduce the paper's Table II and figures, on its "
                                     "linear Pade model and on the rig with the true delay")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="report folder (default: logs/paper-<time>/)")
    p.add_argument("--quick", action="store_true",
                   help="small budget and short tuning episodes (minutes -> seconds)")
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="seeds per optimizer for the baselines (default 3; 2 with --quick)")
    p.add_argument("--json", action="store_true", help="print report.json to stdout")



def _paper(args: argparse.Namespace) -> int:
    from cosim.studies.paper_results import ReportSettings
    from cosim.studies.report import build_report
    from rig.errors import ConfigError

    if args.seeds is not None and args.seeds < 1:
        raise ConfigError("--seeds must be at least 1")
    if args.quick:
        settings = ReportSettings.quick_settings(**({"seeds": args.seeds} if args.seeds else {}))
    else:
        settings = ReportSettings(**({"seeds": args.seeds} if args.seeds else {}))
    out = args.out or LOG_DIR / f"paper-{time.strftime('%Y%m%d-%H%M%S')}"

    def progress(msg: str) -> None:
        if not args.json:
            print(msg, file=sys.stderr, flush=True)

    report = build_report(settings, out, progress=progress)
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
        return 0
    print((out / "report.md").read_text())
    print(f"Report: {out / 'report.md'}")
    return 0


HANDLERS = {"paper": _paper}
