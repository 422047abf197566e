"""``hman recognise DIR``: object recognition from a campaign's recordings (the paper's §V)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from .common import check_output_dir, non_negative_int, positive_int

# recognition (scikit-learn, scipy.stats) is imported when this command runs, not at parser
# build time: every `hman …` builds the whole parser, and the import would cost `hman sim`,
# `hman run` and `hman check` ~0.5 s each (tens of seconds under the vcan VM's TCG).


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recognise",
        help="recognise objects from recorded trials: NB + GMM on the paper's five feature sets",
        description="Load every recording under DIR (e.g. made by `hman campaign`), extract the feature "
        "sets MP, SF, CSSF, EMP1, EMP2 (docs/recognition.md), classify with Gaussian Naive Bayes in "
        "repeated stratified 4-fold CV, cluster with a GMM scored by NMI, and print the results beside "
        "the paper's. Bad or unfinished files are skipped with a warning.",
    )
    p.add_argument("dir", metavar="DIR", help="campaign folder (recordings, searched recursively)")
    p.add_argument(
        "--repeats", type=positive_int, help="CV repetitions (default: recognition.classify.REPEATS)"
    )
    p.add_argument(
        "--gmm-repeats",
        type=non_negative_int,
        help="GMM repetitions (default: recognition.classify.GMM_REPEATS)",
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="seed of the CV splits and GMM inits (default: %(default)s)",
    )
    p.add_argument(
        "--jobs", type=positive_int, default=2, help="processes loading recordings (default: %(default)s)"
    )
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="ignore and do not write DIR's feature cache (recognition.report.CACHE_NAME)",
    )
    p.add_argument("--no-subsets", action="store_true", help="skip the MP subset table")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of tables")
    p.add_argument("--plot", metavar="OUT_DIR", help="write confusion matrices and bar charts (PNG) there")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.plot:  # before the analysis, which takes minutes
        check_output_dir(args.plot, "--plot")
    from recognition import classify, report

    if args.repeats is None:
        args.repeats = classify.REPEATS
    if args.gmm_repeats is None:
        args.gmm_repeats = classify.GMM_REPEATS
    if args.repeats < 1 or args.gmm_repeats < 0:
        print("hman recognise: --repeats must be ≥ 1 and --gmm-repeats ≥ 0", file=sys.stderr)
        return 2

    def warn(line: str) -> None:
        print(f"hman recognise: {line}", file=sys.stderr)

    t0 = time.monotonic()
    shown = -1.0

    def progress(done: int, total: int, from_cache: int) -> None:
        # a line at the start, every 10 s and at the end: decoding is ~2 s a file per worker
        nonlocal shown
        now = time.monotonic() - t0
        if done in (0, total) or now - shown >= 10.0:
            shown = now
            print(
                f"hman recognise: decoded {done}/{total} recordings ({from_cache} from the cache), {now:.0f} s",
                file=sys.stderr,
                flush=True,
            )

    try:
        table = report.build_table(
            args.dir, jobs=args.jobs, cache=not args.no_cache, warn=warn, progress=progress
        )
    except FileNotFoundError as exc:
        print(f"hman recognise: {exc}", file=sys.stderr)
        return 2
    classes = table.classes
    counts = {c: table.objects.count(c) for c in classes}
    if len(classes) < 2 or min(counts.values()) < 2:
        print(
            f"hman recognise: need ≥ 2 objects with ≥ 2 completed trials each in {args.dir} "
            f"(found {counts or 'none'})",
            file=sys.stderr,
        )
        return 2
    rep = report.evaluate(
        table,
        repeats=args.repeats,
        gmm_repeats=args.gmm_repeats,
        seed=args.seed,
        mp_subsets=not args.no_subsets,
        folder=str(args.dir),
    )
    if args.json:
        print(json.dumps(report.to_dict(rep), indent=1))
    else:
        print(report.format_text(rep))
    if args.plot:
        for p in report.plot(rep, args.plot):
            print(f"wrote {p}", file=sys.stderr if args.json else sys.stdout)
    return 0
