#!/usr/bin/env python
"""Mutation testing of bushframe's numerical core with cosmic-ray (``pip install -e ".[mutation]"``).

Each module is mutated one change at a time (an operator swapped, a constant
changed, a comparison flipped, ...) and the fast tests relevant to it are run
against every mutant; a mutant those tests fail on is *killed*, one they
pass on *survived*. The score is killed / (killed + survived).

Usage (from the repository root)::

    python scripts/mutation_test.py                       # the default modules below
    python scripts/mutation_test.py plugins/ bushframe/assembler/equations.py
    python scripts/mutation_test.py bushframe/gl/ --jobs 2  # a package: every module in it
    python scripts/mutation_test.py plugins/spring.py --tests "tests/test_contract.py -k spring"
    # after adding tests: only the earlier run's survivors, against the new tests
    python scripts/mutation_test.py bushframe/gl/ --retest out/mutation --tests tests/test_gl_edges.py \
        --out out/mutation-after
    python scripts/mutation_test.py bushframe/gl/fast.py --time-limit 30   # a random sample within 30 min

Arguments are module files or package folders (so the script keeps working
when a module becomes a package). The tests run against a module are the
first entry of :data:`SELECTIONS` whose path prefix matches it, unless
``--tests`` gives them. Nothing in the working tree is modified: every
module is mutated in a scratch copy of the repository (``PYTHONPATH`` points
there, so the installed bushframe and ``bushframe_plugins`` resolve to the
copy). The result is a summary table on stdout and, in ``--out`` (default
``out/mutation``), ``summary.json``, one ``<module>.survivors.md`` with
the diff of every surviving mutant and the cosmic-ray session database
``<module>.session.sqlite`` (what ``--retest`` reads; the results of an
interrupted run stay readable in it). Mutants inside annotations that are
never evaluated (``from __future__ import annotations``) are skipped.

It takes minutes to hours (seconds per mutant, the module's size times the
operators): run it when the modules it covers change, not in every CI run.
One process on a loaded 2-core machine took 6.5 min for ``bushframe/gl/weights.py``
(344 mutants), 13.5 min for ``buffers.py`` (168), 12 min for ``engines.py`` (333),
49 min for ``fast.py`` (695, with the selection of test_gl, test_gl_memory and
test_gl_edges: 5.6 s per run unmutated; test_gl_fast, now in its selection, adds
about 1.7 s) and 27 min for ``bushframe/solvers/hb/residual.py`` (750). A
``--retest`` of the survivors against new tests takes 1-7 min per module
(4.6 min for fast.py's 253 survivors against test_gl_fast).
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Modules mutated when none are given (``bushframe/gl.py`` or, once it is a package, ``bushframe/gl/``:
#: a path that does not exist is skipped with a message).
DEFAULT_MODULES = ("plugins/", "bushframe/assembler/equations.py", "bushframe/gl.py", "bushframe/gl/",
                   "bushframe/solvers/hb/residual.py")

#: pytest options of every mutant's run: stop at the first failure, no cache, no plugins the tests do not need
#: (the hypothesis and benchmark plugins cost seconds of start-up per mutant).
_FAST = "-x -q -p no:cacheprovider -o addopts= -p no:benchmark -p no:hypothesispytest -m 'not slow'"

#: Operators left out: replacing an arithmetic operator by a bitwise, shift, matrix, floor-division or modulo
#: operator (or negation by ``~``/``not``) raises a TypeError on float arrays, so such a mutant is killed by
#: any test that runs the line and tells nothing about the tests' strength.
EXCLUDED_OPERATORS = (r"core/ReplaceBinaryOperator_\w+_(BitOr|BitAnd|BitXor|LShift|RShift|MatMult|FloorDiv|Mod)$",
                      r"core/ReplaceUnaryOperator_\w+_(Invert|Not)$")

#: (path prefix, pytest arguments): the fast tests that exercise each module, first match wins.
#: ``{types}`` becomes the element type names a plugin module registers (a -k expression).
SELECTIONS = (
    ("plugins/", "tests/test_contract.py tests/test_elements.py tests/test_plugin_laws.py "
                 "tests/test_docs.py -k '(test_contract and ({types})) or test_elements or test_plugin_laws "
                 "or impedance_formula or cubic_spring'"),
    ("bushframe/assembler/", "tests/test_assembler.py tests/test_equations.py tests/test_contract.py "
                             "-k 'test_assembler or test_equations or pumping_area'"),
    # the weights: the tests of the weights and of whole-signal derivatives (the engines' tests add seconds
    # per mutant and check the weights only through the engines)
    ("bushframe/gl/weights.py", "tests/test_gl.py tests/test_gl_memory.py tests/test_gl_edges.py "
                                "-k 'weights or power_law or caputo or sin_ or symbol or derivative or periodic "
                                "or bad_arguments'"),
    # the engine contract and the direct engine: all but the two memory tests that push 20000 samples into
    # FastHistory and 10000 into a 300000-sample n_max (4 of the 7.5 s per mutant)
    ("bushframe/gl/engines.py", "tests/test_gl.py tests/test_gl_edges.py tests/test_gl_memory.py "
                                "-k 'not held_memory_follows_samples_pushed and not equal_through_growth_and_keep'"),
    # fast.py and buffers.py: every gl test, with FastHistory's budgets and bookkeeping (test_gl_fast.py)
    ("bushframe/gl", "tests/test_gl.py tests/test_gl_memory.py tests/test_gl_edges.py tests/test_gl_fast.py"),
    # the residual: the HB tests that evaluate it at the instants and solve small batches (kernel against the
    # assembler path, linear exactness, internal states, invariants, failures), not the larger solves that
    # repeat them (the RK4/GL agreement, continuation, batch parts, k_tol, III = IV-0: 5.5 of the 7 s)
    ("bushframe/solvers/hb/residual.py", "tests/test_hb.py tests/test_hb_residual.py -k 'kernel_equals or "
                                         "linear_network or internal_state or linear_traces or volume_balance "
                                         "or non_convergence or unresolved or element_diagnostics or residual'"),
    ("bushframe/solvers/hb/", "tests/test_hb.py"),
)


def _expand(paths: list[str]) -> list[Path]:
    """Module files of the arguments (a folder: its .py files except empty ones), relative to the root."""
    out = []
    for arg in paths:
        p = (ROOT / arg).resolve()
        if not p.exists():
            if arg in DEFAULT_MODULES:
                continue
            print(f"skipping {arg}: no such file or folder (renamed or split into a package?)", file=sys.stderr)
            continue
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        out += [f.relative_to(ROOT) for f in files if _has_code(f)]
    return out


def _has_code(path: Path) -> bool:
    """Whether a module has more than a docstring (nothing to mutate otherwise)."""
    body = ast.parse(path.read_text(encoding="utf-8")).body
    return any(not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)) for n in body)


def _type_names(module: Path) -> list[str]:
    """Element type names registered by a plugin module (from pyproject.toml's entry points)."""
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    eps = meta["project"]["entry-points"]["bushframe.elements"]
    mod = "bushframe_plugins." + module.stem
    return [name for name, target in eps.items() if target.split(":")[0] == mod]


def selection(module: Path, tests: str | None, root: Path = ROOT) -> str:
    """pytest arguments for ``module`` (test files that ``root`` does not have are left out)."""
    if tests:
        return tests
    text = module.as_posix()
    for prefix, args in SELECTIONS:
        if text.startswith(prefix):
            names = _type_names(module) or ["nothing_registered"]
            args = args.replace("{types}", " or ".join(names))
            # test files of the selection that do not exist (yet) are left out
            return " ".join(a for a in args.split(" ") if not (a.endswith(".py") and not (root / a).is_file()))
    raise SystemExit(f"no test selection for {text}: pass --tests")


def _scratch_copy(rev: str | None = None) -> Path:
    """A copy of the repository's files in a temporary folder: as in the working tree (tracked and new
    files), or as committed in ``rev``."""
    dest = Path(tempfile.mkdtemp(prefix="bushframe-mutation-"))
    if rev:
        archive = subprocess.run(["git", "archive", rev], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        (dest / "bushframe_plugins").symlink_to("plugins", target_is_directory=True)
        return dest
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    (dest / "bushframe_plugins").symlink_to("plugins", target_is_directory=True)
    return dest


def _env(scratch: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(scratch), MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def _results(db_path: Path) -> list[dict]:
    from cosmic_ray.work_db import WorkDB, use_db  # noqa: PLC0415 - only with the optional extra

    out = []
    with use_db(str(db_path), WorkDB.Mode.open) as db:
        for item, result in db.completed_work_items:
            m = item.mutations[0]
            outcome = result.test_outcome.value if result.test_outcome else result.worker_outcome.value
            out.append({"operator": m.operator_name, "occurrence": m.occurrence, "line": m.start_pos[0],
                        "outcome": outcome, "diff": result.diff or ""})
    return out


def _stem(module: Path) -> str:
    return re.sub(r"[^\w.-]", "_", module.as_posix())


def _annotation_spans(path: Path) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(start, end) positions (line, column) of the annotations of a module that never evaluates them
    (``from __future__ import annotations``); empty for a module that does."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    if not any(isinstance(n, ast.ImportFrom) and n.module == "__future__" and
               any(a.name == "annotations" for a in n.names) for n in tree.body):
        return []
    spans = []
    for node in ast.walk(tree):
        found = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            found = [node.returns] + [x.annotation for x in (a.posonlyargs + a.args + a.kwonlyargs
                                                              + [a.vararg, a.kwarg]) if x is not None]
        elif isinstance(node, ast.AnnAssign):
            found = [node.annotation]
        spans += [((n.lineno, n.col_offset), (n.end_lineno, n.end_col_offset)) for n in found if n is not None]
    return spans


def _skip_annotations(db_path: Path, module: Path) -> int:
    """Mark the mutants inside never-evaluated annotations skipped (``int | None`` to ``int + None`` changes
    nothing a test can see); returns how many."""
    from cosmic_ray.work_db import WorkDB, use_db  # noqa: PLC0415 - only with the optional extra
    from cosmic_ray.work_item import WorkerOutcome, WorkResult  # noqa: PLC0415

    spans = _annotation_spans(module)
    n = 0
    with use_db(str(db_path), WorkDB.Mode.open) as db:
        for item in list(db.pending_work_items):
            m = item.mutations[0]
            if any(lo <= tuple(m.start_pos) and tuple(m.end_pos) <= hi for lo, hi in spans):
                db.set_result(item.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED,
                                                      output="in an annotation that is never evaluated"))
                n += 1
    return n


def _carry_over(old_db: Path, new_db: Path) -> int:
    """Copy the outcomes other than *survived* of ``old_db`` into ``new_db``; returns how many.

    The mutants are matched by operator, occurrence and position (the mutated module must be unchanged).
    A mutant killed by a selection stays killed by any selection that contains it, so only the survivors
    are tested again; the mutants ``old_db`` never ran (an interrupted run) are marked skipped, so that the
    result covers the same mutants as the earlier run.
    """
    from cosmic_ray.work_db import WorkDB, use_db  # noqa: PLC0415 - only with the optional extra
    from cosmic_ray.work_item import WorkerOutcome, WorkResult  # noqa: PLC0415

    if not old_db.is_file():
        raise SystemExit(f"--retest: no session database {old_db}")

    def key(item):
        m = item.mutations[0]
        return m.operator_name, m.occurrence, tuple(m.start_pos), tuple(m.end_pos)

    with use_db(str(old_db), WorkDB.Mode.open) as db:
        old = {key(item): result for item, result in db.completed_work_items}
    n = 0
    with use_db(str(new_db), WorkDB.Mode.open) as db:
        for item in list(db.pending_work_items):
            result = old.get(key(item))
            if result is None:
                db.set_result(item.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED,
                                                      output=f"not run in {old_db}"))
            elif (result.test_outcome.value if result.test_outcome else result.worker_outcome.value) != "survived":
                db.set_result(item.job_id, result)
                n += 1
    return n


def mutate_module(module: Path, tests: str | None, timeout: float | None, out_dir: Path,
                  rev: str | None = None, retest: Path | None = None, time_limit: float | None = None) -> dict:
    """Run cosmic-ray on one module in a scratch copy; returns its summary (and writes the survivors)."""
    scratch = _scratch_copy(rev)
    try:
        env = _env(scratch)
        command = f"{sys.executable} -m pytest {_FAST} {selection(module, tests, scratch)}"
        t0 = time.monotonic()
        base = subprocess.run(command, shell=True, cwd=scratch, env=env, capture_output=True, text=True)
        baseline_s = time.monotonic() - t0
        if base.returncode != 0:
            raise SystemExit(f"{module}: the selected tests fail without a mutation:\n{base.stdout[-3000:]}")
        cfg = scratch / "cosmic-ray.toml"
        cfg.write_text("[cosmic-ray]\n"
                       f"module-path = {json.dumps(module.as_posix())}\n"
                       f"timeout = {timeout or max(30.0, 4 * baseline_s):.1f}\n"
                       "excluded-modules = []\n"
                       f"test-command = {json.dumps(command)}\n\n"
                       "[cosmic-ray.distributor]\nname = \"local\"\n\n"
                       "[cosmic-ray.filters.operators-filter]\n"
                       f"exclude-operators = {json.dumps(list(EXCLUDED_OPERATORS))}\n", encoding="utf-8")
        # the session database is kept in out_dir: an interrupted run's results can be read from it (and
        # --retest reads it)
        out_dir.mkdir(parents=True, exist_ok=True)
        db = out_dir / f"{_stem(module)}.session.sqlite"
        db.unlink(missing_ok=True)
        cr = [str(Path(sys.executable).parent / "cosmic-ray")]
        subprocess.run(cr + ["init", str(cfg), str(db)], cwd=scratch, env=env, check=True, capture_output=True)
        subprocess.run([str(Path(sys.executable).parent / "cr-filter-operators"), str(db), str(cfg)], cwd=scratch,
                       env=env, check=True, capture_output=True)
        skipped = _skip_annotations(db, scratch / module)
        if skipped:
            print(f"{module}: {skipped} mutants in annotations skipped", file=sys.stderr)
        if retest:
            carried = _carry_over(retest / db.name, db)
            print(f"{module}: {carried} mutants keep their outcome of {retest}", file=sys.stderr)
        t0 = time.monotonic()
        _exec(cr + ["exec", str(cfg), str(db)], scratch, env, time_limit, module)
        elapsed = time.monotonic() - t0
        results = _results(db)
        not_run = _not_run(db)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return _summarise(module, command, results, baseline_s, elapsed, out_dir, not_run)


def _exec(cmd: list[str], cwd: Path, env: dict, time_limit: float | None, module: Path) -> None:
    """Run ``cosmic-ray exec``; stopped (its process group) after ``time_limit`` seconds, keeping what ran."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=time_limit)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.communicate()
        print(f"{module}: stopped at the time limit ({time_limit / 60:.0f} min): the mutants run so far are "
              "counted, the others reported as not run", file=sys.stderr)
        return
    if proc.returncode:
        raise SystemExit(f"{module}: cosmic-ray exec failed:\n{err[-3000:]}")


def _not_run(db_path: Path) -> int:
    from cosmic_ray.work_db import WorkDB, use_db  # noqa: PLC0415 - only with the optional extra

    with use_db(str(db_path), WorkDB.Mode.open) as db:
        return db.num_work_items - db.num_results


def _summarise(module: Path, command: str, results: list[dict], baseline_s, elapsed, out_dir: Path,
               not_run: int = 0) -> dict:
    counts = {k: sum(1 for r in results if r["outcome"] == k) for k in ("killed", "survived", "incompetent",
                                                                      "skipped")}
    tested = counts["killed"] + counts["survived"]
    survivors = [r for r in results if r["outcome"] == "survived"]
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = _stem(module)
    lines = [f"# Surviving mutants of {module.as_posix()}\n", f"tests: `{command}`\n"]
    for r in sorted(survivors, key=lambda r: r["line"]):
        lines.append(f"\n## line {r['line']}: {r['operator']} #{r['occurrence']}\n\n```diff\n{r['diff']}\n```\n")
    (out_dir / f"{stem}.survivors.md").write_text("".join(lines), encoding="utf-8")
    return {"module": module.as_posix(), "mutants": len(results) - counts["skipped"], **counts, "not_run": not_run,
            "score": counts["killed"] / tested if tested else None, "tests": command,
            "baseline_s": round(baseline_s, 1), "run_s": round(elapsed, 1),
            "survivors": [f"line {r['line']}: {r['operator']} #{r['occurrence']}" for r in survivors]}


def _table(rows: list[dict]) -> str:
    head = f"{'module':44} {'mutants':>7} {'killed':>6} {'surv.':>5} {'score':>6} {'time':>8}"
    out = [head, "-" * len(head)]
    for r in rows:
        score = "-" if r["score"] is None else f"{100 * r['score']:.1f}%"
        out.append(f"{r['module']:44} {r['mutants']:7d} {r['killed']:6d} {r['survived']:5d} {score:>6} "
                   f"{r['run_s'] / 60:6.1f} m")
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["module"].split("/")[0] if r["module"].startswith("plugins/") else r["module"],
                          []).append(r)
    for name, rs in groups.items():
        if len(rs) > 1:
            k, s = sum(r["killed"] for r in rs), sum(r["survived"] for r in rs)
            out.append(f"{name + '/ (all)':44} {sum(r['mutants'] for r in rs):7d} {k:6d} {s:5d} "
                       f"{100 * k / max(k + s, 1):5.1f}% {sum(r['run_s'] for r in rs) / 60:6.1f} m")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help="module files or package folders (default: %(default)s)",
                    default=list(DEFAULT_MODULES))
    ap.add_argument("--tests", help="pytest arguments instead of the selection of SELECTIONS")
    ap.add_argument("--jobs", type=int, default=1, help="modules mutated at the same time (one process each)")
    ap.add_argument("--timeout", type=float, help="seconds per mutant's test run (default: 4x the baseline)")
    ap.add_argument("--out", default="out/mutation", help="folder of summary.json and the survivors' diffs")
    ap.add_argument("--rev", help="mutate the files as committed in this git revision (default: the working tree)")
    ap.add_argument("--time-limit", type=float, help="minutes per module: the run stops there and reports the "
                                                      "mutants run so far (a random sample of them)")
    ap.add_argument("--retest", help="the --out folder of an earlier run of the same modules: only its survivors "
                                     "are tested again (with --tests: the tests added since), the others keep "
                                     "their outcome (mutants it did not reach are skipped)")
    args = ap.parse_args(argv)
    modules = _expand(args.modules)
    if not modules:
        return 2
    out_dir = (ROOT / args.out).resolve()
    retest = (ROOT / args.retest).resolve() if args.retest else None
    time_limit = 60 * args.time_limit if args.time_limit else None
    t0 = time.monotonic()
    if args.jobs > 1:
        from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415 - each job is a subprocess tree

        with ThreadPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(lambda m: mutate_module(m, args.tests, args.timeout, out_dir, args.rev, retest, time_limit), modules))
    else:
        rows = [mutate_module(m, args.tests, args.timeout, out_dir, args.rev, retest, time_limit) for m in modules]
    (out_dir / "summary.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    print(_table(rows))
    print(f"\nwall time {(time.monotonic() - t0) / 60:.1f} min; survivors' diffs in {out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
