"""``hman recognise``: object recognition from recorded trials (the paper's §V).

* ``hman recognise DIR [--out REPORT_DIR]``: cross-validated NB + GMM on the five feature sets,
  the tables beside the paper's; with ``--out`` the report folder (report.md, features.csv,
  results.json, PNG figures).
* ``hman recognise fit DIR -o MODEL [--features SET]``: train the NB on every trial → a JSON model.
* ``hman recognise predict MODEL FILE…``: the predicted object, its posterior and the runner-up.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import check_output_dir, non_negative_int, positive_int
from .progress import Progress

# recognition (scikit-learn, scipy.stats) is imported when this command runs, not at parser
# build time: every `hman …` builds the whole parser, and the import would cost `hman sim`,
# `hman run` and `hman check` ~0.5 s each (tens of seconds under the vcan VM's TCG).
MODES = ("fit", "predict")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recognise",
        help="recognise objects from recorded trials: NB + GMM on the paper's five feature sets; fit/predict",
        description="Load every recording under DIR (e.g. made by `hman campaign`), extract the feature "
        "sets MP, SF, CSSF, EMP1, EMP2 (docs/recognition.md), classify with Gaussian Naive Bayes in "
        "repeated stratified 4-fold CV, cluster with a GMM scored by NMI, and print the results beside "
        "the paper's. Bad or unfinished files are skipped with a warning. "
        "`hman recognise fit DIR -o MODEL` trains the classifier on all of DIR's trials (a JSON model); "
        "`hman recognise predict MODEL FILE…` names the object of each recording.",
        usage="hman recognise DIR [options] | fit DIR -o MODEL [--features SET] | predict MODEL FILE… [--json]",
    )
    p.add_argument(
        "dir", metavar="DIR", help="campaign folder (recordings, searched recursively); or fit / predict"
    )
    p.add_argument("paths", nargs="*", metavar="ARG", help="fit: DIR; predict: MODEL FILE…")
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
        "--jobs",
        type=positive_int,
        default=2,
        help="processes loading recordings and running the CV and GMM repetitions (default: %(default)s)",
    )
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="ignore and do not write DIR's feature cache (recognition.report.CACHE_NAME)",
    )
    p.add_argument("--no-subsets", action="store_true", help="skip the MP subset table")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of tables")
    p.add_argument("--plot", metavar="OUT_DIR", help="write confusion matrices and bar charts (PNG) there")
    p.add_argument(
        "--out",
        metavar="REPORT_DIR",
        help="write report.md, features.csv, results.json and the PNG figures there",
    )
    p.add_argument("-o", "--output", metavar="MODEL", help="fit: the model file to write (JSON)")
    p.add_argument(
        "--features",
        default="MP",
        metavar="SET",
        help="fit: MP, SF, CSSF, EMP1, EMP2 or comma-separated feature names (default: %(default)s)",
    )
    p.set_defaults(func=run)


def _err(line: str) -> None:
    print(f"hman recognise: {line}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    if args.dir == "fit":
        return run_fit(args)
    if args.dir == "predict":
        return run_predict(args)
    if args.paths:
        _err(f"unexpected argument(s) {' '.join(args.paths)} (one DIR; or `fit DIR`, `predict MODEL FILE…`)")
        return 2
    if args.output is not None:
        _err("-o/--output is for `hman recognise fit DIR -o MODEL`; the report folder is --out REPORT_DIR")
        return 2
    return run_report(args)


def _table(args: argparse.Namespace, folder: str):  # type: ignore[no-untyped-def]
    """The feature table of ``folder`` with the decoding progress on stderr (None: reported)."""
    from recognition import report

    bar = Progress("hman recognise:", "decoded")
    try:
        return report.build_table(
            folder,
            jobs=args.jobs,
            cache=not args.no_cache,
            warn=_err,
            progress=lambda done, total, cached: bar.update(
                done, total, f" recordings ({cached} from the cache)"
            ),
        )
    except FileNotFoundError as exc:
        _err(str(exc))
        return None


def _enough(table, folder: str) -> bool:  # type: ignore[no-untyped-def]
    counts = {c: table.objects.count(c) for c in table.classes}
    if len(counts) < 2 or min(counts.values()) < 2:
        _err(f"need ≥ 2 objects with ≥ 2 completed trials each in {folder} (found {counts or 'none'})")
        return False
    return True


def run_report(args: argparse.Namespace) -> int:
    if args.plot:  # before the analysis, which takes minutes
        check_output_dir(args.plot, "--plot")
    from recognition import classify, report

    if args.repeats is None:
        args.repeats = classify.REPEATS
    if args.gmm_repeats is None:
        args.gmm_repeats = classify.GMM_REPEATS
    if args.repeats < 1 or args.gmm_repeats < 0:
        _err("--repeats must be ≥ 1 and --gmm-repeats ≥ 0")
        return 2
    if args.out is not None:  # refuse an unwritable report folder before minutes of analysis
        try:
            report.check_writable(args.out)
        except report.ReportDirError as exc:
            _err(f"--out {exc}")
            return 2
    table = _table(args, args.dir)
    if table is None:
        return 2
    if not _enough(table, args.dir):
        return 2
    bar = Progress("hman recognise:", "repetitions")
    rep = report.evaluate(
        table,
        repeats=args.repeats,
        gmm_repeats=args.gmm_repeats,
        seed=args.seed,
        mp_subsets=not args.no_subsets,
        folder=str(args.dir),
        progress=bar.update,
        jobs=args.jobs,
    )
    if args.json:
        print(json.dumps(report.to_dict(rep), indent=1))
    else:
        print(report.format_text(rep))
    info = sys.stderr if args.json else sys.stdout
    if args.plot:
        for p in report.plot(rep, args.plot):
            print(f"wrote {p}", file=info)
    if args.out is not None:
        try:
            written = report.write_report(rep, table, args.out)
        except (OSError, ImportError) as exc:
            _err(f"--out {args.out}: {exc}")
            return 1
        print(
            f"wrote {len(written)} files to {args.out}/ (report.md, features.csv, results.json, PNG)",
            file=info,
        )
    return 0


def run_fit(args: argparse.Namespace) -> int:
    from recognition import classify, model

    if len(args.paths) != 1 or not args.output:
        _err("usage: hman recognise fit DIR -o MODEL [--features SET]")
        return 2
    folder, out = args.paths[0], Path(args.output)
    try:
        label, select_k, names = model.feature_names(args.features)
    except ValueError as exc:
        _err(f"--features: {exc}")
        return 2
    if not out.parent.is_dir():
        _err(f"-o {out}: folder {out.parent} does not exist")
        return 2
    table = _table(args, folder)
    if table is None:
        return 2
    X = table.columns(names)
    ok = classify.finite_rows(X)
    dropped = int((~ok).sum())
    if dropped:
        _err(f"{dropped} trial(s) left out: a feature of {label} is not finite (e.g. a tap without ψ̂)")
    y = table.y[ok]
    counts = {c: int((y == c).sum()) for c in table.classes}
    if len([c for c in counts.values() if c]) < 2 or min(counts.values()) < 1:
        _err(f"need ≥ 2 objects with a usable trial each in {folder} (found {counts or 'none'})")
        return 2
    m, _ = model.fit(
        X[ok],
        y,
        names,
        label,
        select_k,
        trained_on={"folder": str(folder), "counts": counts},
    )
    try:
        m.save(out)
    except OSError as exc:
        _err(f"-o {out}: {exc.strerror or exc}")
        return 1
    print(
        f"hman recognise fit: {label} ({', '.join(m.features)}) on {int(ok.sum())} trials of "
        f"{len(m.classes)} objects → {out}"
    )
    return 0


def run_predict(args: argparse.Namespace) -> int:
    from recognition import dataset, features, model
    from recognition.recording import RecordingError

    if len(args.paths) < 2:
        _err("usage: hman recognise predict MODEL FILE… [--json]")
        return 2
    try:
        m = model.load(args.paths[0])
    except model.ModelError as exc:
        _err(str(exc))
        return 2
    failed = 0
    out = []
    for f in args.paths[1:]:
        try:
            pred = m.predict(features.extract(dataset.load_trial(f)), source=f)
        except (RecordingError, model.ModelError) as exc:
            _err(f"{exc}")
            failed += 1
            continue
        except OSError as exc:
            _err(f"{f}: {exc.strerror or exc}")
            failed += 1
            continue
        out.append({"file": f, **pred.as_dict()})
        if not args.json:
            print(f"{f}: {pred.line()}")
    if args.json:
        print(json.dumps(out, indent=1))
    return 1 if failed else 0
