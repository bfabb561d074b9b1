"""The pressopt command (pressopt.app.cli): exit codes, help, a reduced study end to end,
identical results with worker processes, and a run killed mid-sweep that resumes."""

import csv
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY, assert_peak, brute_max

from pressopt.app.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[1]

N_POINTS = 3  # the epsilon front of TINY (helpers.py)
N_PARETO_TASKS = 1 + N_POINTS  # anchors + points


def write(tmp_path, text=TINY, name="tiny.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def pressopt(*args, **kw):
    """``python -m pressopt`` in a subprocess (the command a user types)."""
    return subprocess.run(
        [sys.executable, "-m", "pressopt", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
        **kw,
    )


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def front_numbers(folder):
    """The numeric columns of front.csv (design, objectives, metrics)."""
    rows = read_csv(Path(folder) / "front.csv")
    out = []
    for r in rows:
        out.append([float(v) for k, v in r.items() if "[" in k and v != ""])
    return np.array(out)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """One complete serial `pressopt run` of the reduced study."""
    d = tmp_path_factory.mktemp("full")
    study = write(d)
    r = pressopt("run", study, "-q", "-o", d / "out")
    return d, study, d / "out", r


# ----- help and usage ---------------------------------------------------------------------
def test_help_reads_well(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out
    assert "exit codes:" in out and "130" in out and "pressopt run studies/paper.toml" in out
    assert "  3    the results store cannot be used" in out and "  4    another pressopt" in out
    helps = {}
    for name in COMMANDS:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0
        helps[name] = text = capsys.readouterr().out
        assert "STUDY.toml" in text
    assert "--workers" in (main_help := helps["run"]) and "--resume" in main_help
    assert "--scheduler" in main_help and "--output" in main_help and "--quiet" in main_help
    assert "--fresh" in main_help and "--fresh" not in helps["report"].split("exit codes:")[0]
    for name, text in helps.items():  # every command with an output folder can wait for it
        assert ("[--wait]" in text) == (name not in ("check", "validate")), name


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["frobnicate"],
        ["run"],
        ["run", "x.toml", "--bogus"],
        ["run", "x.toml", "--workers", "two"],
        ["run", "x.toml", "--workers", "-1"],
    ],
)
def test_usage_errors_exit_2(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    assert code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and ("usage:" in err or "error" in err)


def test_check_valid_and_invalid_studies(tmp_path, capsys):
    assert main(["check", str(ROOT / "studies" / "paper.toml")]) == 0
    assert "ok: study 'paper'" in capsys.readouterr().out
    bad = write(tmp_path, TINY.replace('r = "50 mm"', 'r = "50 rpm"'), "bad.toml")
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f'pressopt: error: {bad}: drive.r = "50 rpm"')
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "no such study file" in capsys.readouterr().err


@pytest.mark.slow
def test_user_mistakes_give_no_traceback(tmp_path, capsys):
    bad = write(tmp_path, TINY + '[solver]\nbackend = "gurobi"\n', "bad.toml")
    r = pressopt("run", bad)  # the real command: no traceback, exit 2
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "solver.backend = \"gurobi\": allowed: ['clarabel', 'osqp']" in r.stderr
    tiny = str(write(tmp_path))
    assert main(["evaluate", tiny, "--set", "r=48 mm", "-o", str(tmp_path / "o")]) == 2
    assert "r is not a free design variable" in capsys.readouterr().err
    assert main(["evaluate", tiny, "--set", "l=90 cm", "-o", str(tmp_path / "o")]) == 2
    assert "l = 900 mm is outside its bounds [150, 400] mm" in capsys.readouterr().err
    assert main(["evaluate", tiny, "--set", "l", "-o", str(tmp_path / "o")]) == 2
    assert "expected NAME=QUANTITY" in capsys.readouterr().err


@pytest.mark.slow
def test_python_m_pressopt_version():
    r = pressopt("--version")
    assert r.returncode == 0 and r.stdout.startswith("pressopt ")


def test_failed_solve_exits_1(tmp_path, capsys):
    study = write(tmp_path, TINY + "[solver]\nmax_iter = 1\n")
    code = main(["optimize", str(study), "-q", "-o", str(tmp_path / "out")])
    cap = capsys.readouterr()
    err, out = cap.err, cap.out
    assert code == 1, err
    doc = json.loads((tmp_path / "out" / "failed" / "results.json").read_text())
    assert doc["optimum"]["status"] == "MAX_ITER" and not doc["optimum"]["success"]
    # an unconverged result is the best design found, not an optimum, in the terminal and
    # in designs.csv
    assert "(best found: MAX_ITER" in out and "optimum" not in out.splitlines()[1]
    rows = (tmp_path / "out" / "failed" / "designs.csv").read_text().splitlines()
    assert rows[2].startswith("best found,")
    assert "Traceback" not in err
    assert "holds no complete results yet" in err
    assert not (tmp_path / "out" / "results.json").exists()


def _result_files(folder):
    """The result files of a folder and their bytes (not the store, not the lock)."""
    return {
        p.name: p.read_bytes()
        for p in Path(folder).iterdir()
        if p.is_file() and not p.name.startswith(("results.sqlite", ".pressopt"))
    }


def _assert_manifest_names_the_set(folder, complete=True):
    import hashlib

    m = json.loads((Path(folder) / "manifest.json").read_text())
    files = set(_result_files(folder)) - {"manifest.json"}
    assert set(m["files"]) == files and m["complete"] is complete
    for name, entry in m["files"].items():
        data = (Path(folder) / name).read_bytes()
        assert entry["sha256"] == hashlib.sha256(data).hexdigest() and entry["bytes"] == len(data)
    return m


def test_a_failed_run_keeps_the_last_complete_results(tmp_path, capsys):
    """Issue item 1: a failed run (max_iter = 1, exit 1) replaced results.json and
    designs.csv of the last good run. It keeps the complete set as it is, writes its own
    into failed/ and says where; the next complete set ends the failed one."""
    good = write(tmp_path)
    bad = write(tmp_path, TINY + "[solver]\nmax_iter = 1\n", "bad.toml")
    out = tmp_path / "out"
    assert main(["evaluate", str(good), "--set", "l=240 mm", "-q", "-o", str(out)]) == 0
    before = _result_files(out)
    assert set(before) == {"results.json", "designs.csv", "manifest.json"}
    _assert_manifest_names_the_set(out)
    capsys.readouterr()
    assert main(["optimize", str(bad), "-q", "-o", str(out)]) == 1
    stdout, err = capsys.readouterr()
    assert _result_files(out) == before  # byte for byte
    failed = out / "failed"
    doc = json.loads((failed / "results.json").read_text())
    assert doc["optimum"]["status"] == "MAX_ITER"
    m = _assert_manifest_names_the_set(failed, complete=False)
    assert m["command"] == "pressopt optimize" and m["exit"] == 1
    assert (
        f"the run failed: its results are in {failed}{os.sep} (results.json, designs.csv)" in err
        and f"{out} keeps the last complete results (`pressopt evaluate`" in err
    )
    assert f"wrote {failed / 'results.json'}, {failed / 'designs.csv'}" in stdout
    assert main(["evaluate", str(good), "-q", "-o", str(out)]) == 0
    assert not failed.exists()
    assert _assert_manifest_names_the_set(out)["command"] == "pressopt evaluate"


def test_a_command_replaces_the_whole_set(tmp_path, capsys):
    """Issue item 1: `pressopt evaluate` into a folder of a full run replaced results.json
    and designs.csv under the old report, front.csv and sensitivity.csv. The folder
    holds one set: the earlier files it does not write are removed, and it says so."""
    out = tmp_path / "out"
    out.mkdir()
    for name in ("report.html", "results.json", "designs.csv", "front.csv", "sensitivity.csv"):
        (out / name).write_text("of an earlier run")  # as pressopt wrote before manifests
    (out / "notes.txt").write_text("the user's own")
    study = write(tmp_path)
    assert main(["evaluate", str(study), "-q", "-o", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert set(_result_files(out)) == {"results.json", "designs.csv", "manifest.json", "notes.txt"}
    assert "of an earlier run" not in (out / "results.json").read_text()
    assert (
        f"removed front.csv, report.html, sensitivity.csv of the earlier results in {out}" in stdout
        and f"pressopt run {study} --resume -o {out}" in stdout
    )
    m = json.loads((out / "manifest.json").read_text())
    assert set(m["files"]) == {"results.json", "designs.csv"}
    assert not [p for p in out.iterdir() if p.name.startswith(".pressopt-")]  # no leftovers


def test_report_without_results_exits_2(tmp_path, capsys):
    assert main(["report", str(write(tmp_path)), "-o", str(tmp_path / "empty")]) == 2
    assert "run `pressopt run" in capsys.readouterr().err


def test_evaluate_a_design_beside_the_baseline(tmp_path, capsys):
    code = main(["evaluate", str(write(tmp_path)), "--set", "l=240 mm", "-o", str(tmp_path / "o")])
    out, err = capsys.readouterr()
    assert code == 0, err
    rows = {row["design"]: row for row in read_csv(tmp_path / "o" / "designs.csv")}
    assert float(rows["baseline"]["l [mm]"]) == pytest.approx(200.0)
    assert float(rows["design"]["l [mm]"]) == pytest.approx(240.0)
    assert float(rows["baseline"]["stroke [mm]"]) == pytest.approx(100.05, abs=0.01)
    assert "l " in out and "+20.0 %" in out


def test_the_set_example_is_a_free_variable(tmp_path, capsys):
    """`evaluate --set` shows an example with a free variable of the study at its start."""
    tiny = str(write(tmp_path))  # l and e free; r fixed at 50 mm
    for bad in ("x=1", "r=48 mm"):
        assert main(["evaluate", tiny, "--set", bad, "-q", "-o", str(tmp_path / "o")]) == 2
        assert 'e.g. --set "l=200 mm"' in capsys.readouterr().err
    assert main(["evaluate", tiny, "--set", "l=200 mm", "-q", "-o", str(tmp_path / "o")]) == 0


def test_the_start_line_names_the_study_files_variables(tmp_path, capsys, monkeypatch):
    """Issue 5 (messages): "optimising 5 variables (r, l, e, omega, phi)": the study file
    and the tables say speed. And a run that reuses the optimum, or `pressopt report`
    (which computes nothing), does not say it is optimising."""
    from pressopt.app.runner import Runner
    from pressopt.study import parse_study

    study = parse_study(TINY + '[design.speed]\nbounds = ["240 rpm", "260 rpm"]\n', "t.toml")
    for compute, said in ((True, True), (False, False)):
        runner = Runner(study, tmp_path / "o", compute=compute)
        monkeypatch.setattr(runner, "one", lambda spec, desc="": None)
        try:
            runner.optimum()
        finally:
            runner.close()
        err = capsys.readouterr().err
        assert ("optimising 3 variables (l, e, speed) from the start design" in err) is said
        assert "omega" not in err


def test_verbose_shows_each_task(tmp_path, capsys):
    tiny = str(write(tmp_path))
    assert main(["evaluate", tiny, "-v", "-o", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "study 'tiny' (sha256 " in err and "2 free variables l in [150, 400] mm" in err
    assert "plausibility: every value inside the ranges of a press" in err
    assert re.search(r"  baseline: OK, \d+\.\d\d s \(computed\)", err), err
    assert main(["evaluate", tiny, "-v", "--resume", "-o", str(tmp_path / "o")]) == 0
    assert re.search(r"  baseline: OK, \d+\.\d\d s \(reused\)", capsys.readouterr().err)
    assert main(["evaluate", tiny, "-v", "-q", "-o", str(tmp_path / "o")]) == 0
    assert "baseline: OK" not in capsys.readouterr().err  # --quiet wins
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "-v, --verbose" in capsys.readouterr().out


@pytest.mark.slow
def test_a_closed_pipe_ends_quietly(tmp_path):
    """Issue 15, item 10: `pressopt evaluate STUDY | head -1` ended with "error: cannot
    write: Broken pipe" and exit 2. The reader closes the pipe after the first line."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pressopt",
            "evaluate",
            write(tmp_path),
            "--set",
            "l=240 mm",
            "-o",
            tmp_path / "o",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = proc.stdout.readline()
        proc.stdout.close()  # as `head -1` does
        err = proc.stderr.read()
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert first.strip()
    assert proc.returncode == 0, err
    assert "Broken pipe" not in err and "Traceback" not in err and "Exception" not in err


# ----- end to end ----------------------------------------------------------------------------
@pytest.mark.slow
def test_reduced_study_end_to_end(full_run):
    d, study, out, r = full_run
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["study"]["name"] == "tiny" and len(doc["study"]["hash"]) == 64
    assert doc["optimum"]["success"] and doc["optimum"]["status"] == "CONVERGED"
    opt, base = doc["optimum"]["metrics"], doc["baseline"]["metrics"]
    assert opt["objective"]["value"] < base["objective"]["value"]  # the optimum is better
    assert doc["baseline"]["metrics"]["stroke"]["unit"] == "mm"
    front = doc["front"]
    assert front["objectives"] == ["delta_a", "p_loss"]
    assert len(front["points"]) == 2 + N_POINTS
    assert front["hypervolume"] > 0
    rows = read_csv(out / "designs.csv")
    assert [row["design"] for row in rows] == ["baseline", "optimum"]
    assert {
        "r [mm]",
        "l [mm]",
        "e [mm]",
        "speed [rpm]",
        "phi [deg]",
        "delta_a [m/s^2]",
        "p_loss [J]",
        "peak_bearing_force [kN]",
    } <= set(rows[0])
    frows = read_csv(out / "front.csv")
    assert len(frows) == 2 + N_POINTS and sum(row["knee"] == "True" for row in frows) == 1
    sens = read_csv(out / "sensitivity.csv")
    assert sens and all("sentence" in row for row in sens)
    assert doc["sensitivity"]["parameters"][0]["name"] == "masses.slide"
    assert set(doc["sensitivity"]["elasticities"]) == {"baseline", "optimum"}
    # the summary table: baseline vs optimum with units and changes in %
    assert "quantity" in r.stdout and "baseline" in r.stdout and "%" in r.stdout
    assert "l                   mm" in r.stdout
    report = out / "report.html"
    if report.exists():  # the HTML report (pressopt.report) when present
        assert report.stat().st_size > 10_000
    with sqlite3.connect(out / "results.sqlite") as c:
        keys = {k for (k,) in c.execute("SELECT key FROM tasks")}
    assert {
        "baseline",
        "optimum",
        "pareto/anchors",
        "sensitivity/elasticities",
        "sensitivity/parameter/masses.slide",
    } <= keys
    assert {f"pareto/eps/{i}" for i in range(N_POINTS)} <= keys


@pytest.mark.slow
def test_written_peaks_are_the_refined_extremes(full_run):
    """results.json and designs.csv give the continuous peak torque and bearing force (a
    1e-6 rad brute-force search), not the maxima of a 1 deg grid (0.5-1.4 % low)."""
    from pressopt.study import load_study

    _, study, out, _ = full_run
    doc = json.loads((out / "results.json").read_text())
    rows = {r["design"]: r for r in read_csv(out / "designs.csv")}
    problem = load_study(study).problem()
    for name in ("baseline", "optimum"):
        p = problem.press(np.array(doc[name]["x"]))
        metrics = doc[name]["metrics"]
        for key, col, fun, k in (
            ("peak_torque", "peak_torque [N*m]", lambda t, p=p: p.response(t).torque, 1.0),
            (
                "peak_bearing_force",
                "peak_bearing_force [kN]",
                lambda t, p=p: p.response(t).main_bearing_load,
                1e-3,
            ),
        ):
            brute = brute_max(fun)
            assert_peak(metrics[key]["si"], brute, (name, key))
            assert_peak(float(rows[name][col]), brute * k, (name, col))


@pytest.mark.slow
def test_resume_recomputes_nothing_finished(full_run, capsys):
    d, study, out, _ = full_run
    before = (out / "results.json").read_text()
    assert main(["run", str(study), "-q", "--resume", "-o", str(out)]) == 0
    assert "tasks: 0 computed," in capsys.readouterr().out
    a, b = json.loads(before), json.loads((out / "results.json").read_text())
    assert a["optimum"]["x"] == b["optimum"]["x"]
    assert a["front"]["points"] == b["front"]["points"]
    # the report step alone reads the store and computes nothing either
    assert main(["report", str(study), "-q", "-o", str(out)]) == 0
    assert "tasks: 0 computed," in capsys.readouterr().out


@pytest.mark.slow
def test_workers_give_the_serial_results(full_run, tmp_path):
    d, study, out, _ = full_run
    r = pressopt("pareto", study, "-q", "--workers", "2", "-o", tmp_path / "par")
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(
        front_numbers(tmp_path / "par"), front_numbers(out), rtol=1e-10, atol=1e-12
    )


@pytest.mark.slow
def test_a_failed_run_leaves_the_full_report_alone(full_run, tmp_path, capsys):
    """Issue item 1, with a whole run: a failed `pressopt run` (max_iter = 1) left the
    earlier front.csv and sensitivity.csv beside its own report. The folder keeps the
    complete set byte for byte; the failed run's report is failed/report.html."""
    import shutil

    d, study, out, _ = full_run
    folder = tmp_path / "copy"
    shutil.copytree(out, folder)
    before = _result_files(folder)
    assert {"report.html", "front.csv", "sensitivity.csv", "manifest.json"} <= set(before)
    _assert_manifest_names_the_set(folder)
    bad = write(tmp_path, TINY + "[solver]\nmax_iter = 1\n", "bad.toml")
    assert main(["run", str(bad), "-q", "-o", str(folder)]) == 1
    err = capsys.readouterr().err
    assert _result_files(folder) == before
    assert (folder / "failed" / "report.html").exists()
    assert f"its results are in {folder / 'failed'}{os.sep} (report.html, " in err
    assert "keeps the last complete results (`pressopt " in err  # run, or report (earlier test)


def _wait_for_tasks(
    store: Path, prefix: str, n: int, proc, log: Path | None = None, timeout: float = 240.0
) -> int:
    """Poll the store (read-only) until it holds ``n`` records under ``prefix``."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            err = log.read_text() if log is not None else proc.stderr.read()
            pytest.fail(f"the run ended before it was interrupted: {err}")
        if store.exists():
            try:
                with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5) as c:
                    k = c.execute(
                        "SELECT COUNT(*) FROM tasks WHERE key LIKE ?", (prefix + "%",)
                    ).fetchone()[0]
            except sqlite3.OperationalError:
                k = 0
            if k >= n:
                return k
        time.sleep(0.05)
    pytest.fail("the run stored too few tasks in time")


def _default_sigint():
    """Ctrl-C as at a terminal: a pytest started in the background (``pytest &`` in a
    script) ignores SIGINT, and a child inherits that, so Python would not raise
    KeyboardInterrupt and the interrupted run would finish with exit 0."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_interrupted_sweep_resumes_with_the_same_results(full_run, tmp_path, sig):
    """Kill `pressopt pareto` after a front point is stored; --resume computes only the
    missing tasks and gives the front of the uninterrupted run."""
    d, study, out, _ = full_run
    run_dir = tmp_path / "killed"
    store = run_dir / "results.sqlite"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pressopt", "pareto", str(study), "-q", "-o", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    try:
        _wait_for_tasks(store, "pareto/eps/", 1, proc)
        os.kill(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read()
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "rerun with --resume" in err
        assert "Traceback" not in err
    else:
        assert proc.returncode == -signal.SIGKILL
    with sqlite3.connect(store) as c:
        stored = dict(c.execute("SELECT key, created FROM tasks"))
    done = [k for k in stored if k.startswith("pareto/eps/")]
    assert 1 <= len(done) < N_POINTS, "interrupted mid-sweep"
    total = 2 + N_PARETO_TASKS  # baseline, optimum, anchors, the points
    r = pressopt("pareto", study, "-q", "--resume", "-o", run_dir)
    assert r.returncode == 0, r.stderr
    assert f"tasks: {total - len(stored)} computed, {len(stored)} reused" in r.stdout
    with sqlite3.connect(store) as c:
        after = dict(c.execute("SELECT key, created FROM tasks"))
    assert {k: after[k] for k in stored} == stored  # finished records were not rewritten
    assert len(after) == total
    np.testing.assert_allclose(front_numbers(run_dir), front_numbers(out), rtol=1e-10, atol=1e-12)


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from the parent ids in /proc/*/stat)."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:  # ended meanwhile
                continue
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in parent.items() if pp == p}
        todo.extend(kids - out)
        out |= kids
    return out


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, ended but not yet reaped, counts as gone)."""
    try:
        os.kill(pid, 0)
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (ProcessLookupError, FileNotFoundError):
        return False
    except PermissionError:  # pid reused by someone else's process
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_terminated_parallel_run_stops_its_workers(full_run, tmp_path, sig):
    """Issue 15, item 9: `kill -TERM` of a `--workers 2` run exited 143 without a word
    and left its worker processes running. Like Ctrl-C: the workers stop, the store
    keeps the finished tasks, the resume hint is printed, exit 128 + signal."""
    d, study, out, _ = full_run
    run_dir = tmp_path / "terminated"
    store = run_dir / "results.sqlite"
    # output to files: a process left behind would hold a pipe open, and reading it block
    log = tmp_path / "stderr.txt"
    with open(log, "w") as fh:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "pressopt",
                "pareto",
                str(study),
                "-q",
                "--workers",
                "2",
                "-o",
                str(run_dir),
            ],
            stdout=subprocess.DEVNULL,
            stderr=fh,
            text=True,
        )
    children: set[int] = set()
    try:
        _wait_for_tasks(store, "pareto/anchors", 1, proc, log)  # the sweep's tasks run
        children = _descendants(proc.pid)
        assert len(children) >= 2, "the workers run"
        os.kill(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = log.read_text()
    t0 = time.time()
    while any(_alive(p) for p in children) and time.time() - t0 < 10:
        time.sleep(0.1)
    left = sorted(p for p in children if _alive(p))
    for p in left:  # do not leave them behind on a failure either
        os.kill(p, signal.SIGKILL)
    assert not left, f"processes still running after the run ended: {left}"
    assert proc.returncode == 128 + sig, err
    assert "rerun with --resume" in err and "Traceback" not in err
    with sqlite3.connect(store) as c:  # the store is consistent and holds what finished
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        keys = {k for (k,) in c.execute("SELECT key FROM tasks")}
    assert {"baseline", "optimum"} <= keys and any(k.startswith("pareto/anchors") for k in keys)
    r = pressopt("pareto", study, "-q", "--resume", "-o", run_dir)
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(front_numbers(run_dir), front_numbers(out), rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_dask_cluster_gives_the_serial_results(full_run, tmp_path):
    """--scheduler: the sweep on a local Dask cluster (2 worker processes)."""
    distributed = pytest.importorskip("distributed")
    d, study, out, _ = full_run
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        code = main(
            [
                "pareto",
                str(study),
                "-q",
                "--scheduler",
                cluster.scheduler_address,
                "-o",
                str(tmp_path / "dask"),
            ]
        )
    assert code == 0
    np.testing.assert_allclose(
        front_numbers(tmp_path / "dask"), front_numbers(out), rtol=1e-10, atol=1e-12
    )


@pytest.mark.slow
def test_unreachable_scheduler_is_a_usage_error(tmp_path, capsys):
    pytest.importorskip("distributed")
    code = main(
        [
            "pareto",
            str(write(tmp_path)),
            "-q",
            "--scheduler",
            "tcp://127.0.0.1:9",
            "-o",
            str(tmp_path / "x"),
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler" in err
    assert not (tmp_path / "x" / "results.json").exists()  # nothing was computed


def test_unwritable_output_is_a_usage_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["evaluate", str(write(tmp_path)), "-q", "-o", str(blocker / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pressopt: error: cannot write") and "Traceback" not in err


def test_an_unusable_validation_recording_stops_the_run(tmp_path, capsys):
    """Issue 15, item 12: a recording in [validation] that cannot be read made `run` exit 0
    with a warning. It is a study error (exit 2, one line, nothing written) unless the
    study says optional = true."""
    (tmp_path / "bad.csv").write_text("hello, world\n1, 2\n")  # no time, no sample rate
    study = write(tmp_path, TINY + '[validation]\nrecording = "bad.csv"\n')
    for cmd in ("run", "report"):
        out = tmp_path / f"out-{cmd}"
        assert main([cmd, str(study), "-q", "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("pressopt: error: ")
        assert "tiny.toml: [validation]: " in err and "bad.csv, line 1" in err
        assert "optional = true" in err
        assert not out.exists()  # nothing computed or written


@pytest.mark.slow
def test_an_optional_validation_recording_only_warns(tmp_path, capsys):
    """Issue 15, item 12: with optional = true in [validation] a recording that cannot be
    used is a warning; the report says why it has no validation; --strict fails."""
    (tmp_path / "bad.csv").write_text("hello, world\n1, 2\n")
    quick = TINY.replace("[pareto]\n", "[pareto]\nenabled = false\n").replace(
        "[sensitivity]\n", "[sensitivity]\nenabled = false\n"
    )
    study = write(tmp_path, quick + '[validation]\nrecording = "bad.csv"\noptional = true\n')
    out = tmp_path / "out-optional"
    assert main(["run", str(study), "-q", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning: validation against" in err and "bad.csv, line 1" in err
    assert (out / "results.json").exists()
    report = out / "report.html"
    if report.exists():
        text = report.read_text(encoding="utf-8")
        assert "could not be used: " in text and "bad.csv, line 1" in text
    assert main(["run", str(study), "-q", "--strict", "--resume", "-o", str(out)]) == 1
    capsys.readouterr()
    from pressopt.errors import StudyError
    from pressopt.study import parse_study

    with pytest.raises(StudyError, match="optional"):
        parse_study(quick + '[validation]\nrecording = "bad.csv"\noptional = "yes"\n', study)


def test_resume_of_a_changed_study_says_so(tmp_path, capsys):
    changed = write(tmp_path, TINY + "# changed\n")
    folder = tmp_path / "o"
    assert main(["evaluate", str(changed), "-q", "-o", str(folder)]) == 0
    changed.write_text(TINY + "# changed again\n")
    capsys.readouterr()
    assert main(["evaluate", str(changed), "-q", "--resume", "-o", str(folder)]) == 0
    assert "holds results of another version of study 'tiny'" in capsys.readouterr().err


def test_constraint_table_names_violations(tmp_path, capsys):
    """A design outside a constraint is marked VIOLATED beside the feasible baseline."""
    study = write(
        tmp_path,
        TINY.replace(
            "[constraints.rod_ratio_min]\nbound = 3.0", "[constraints.rod_ratio_min]\nbound = 3.5"
        ),
    )
    assert main(["evaluate", str(study), "-q", "--set", "l=160 mm", "-o", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    line = next(row for row in out.splitlines() if row.startswith("rod_ratio_min"))
    assert ">= 3.5000" in line and "4.0000 ok" in line and "3.2000 VIOLATED" in line


# ----- a damaged or foreign results store (issue item 7, 8) --------------------------------
def _one_error_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("pressopt: error: "), err
    assert "Traceback" not in err
    return err


def test_a_damaged_store_is_one_line_with_its_own_exit_code(tmp_path, capsys):
    """Issue item 7: garbage in the middle of results.sqlite raised sqlite3.DatabaseError
    (exit 1, "a solve failed"). Every command says in one line which file is damaged and
    what to do, with exit 3; --fresh sets the store aside and starts again."""
    study, folder = str(write(tmp_path)), tmp_path / "o"
    assert main(["evaluate", study, "-q", "-o", str(folder)]) == 0
    store = folder / "results.sqlite"
    size = store.stat().st_size
    with open(store, "r+b") as fh:  # pages 2 to the one before the last
        fh.seek(4096)
        fh.write(np.random.default_rng(3).bytes(size - 2 * 4096))
    capsys.readouterr()
    for argv in (["evaluate", study, "--resume"], ["optimize", study], ["report", study]):
        assert main([*argv, "-q", "-o", str(folder)]) == 3, argv
        err = _one_error_line(capsys.readouterr().err)
        assert f"{store}: the results store is damaged" in err
        assert "--fresh" in err and "another -o folder" in err
    assert main(["evaluate", study, "-q", "--fresh", "-o", str(folder)]) == 0
    assert (folder / "results.sqlite.old").exists()
    assert main(["evaluate", study, "-q", "--resume", "-o", str(folder)]) == 0
    assert "tasks: 0 computed, 1 reused" in capsys.readouterr().out


def test_an_old_pickle_store_is_refused(tmp_path, capsys):
    """Issue item 8: a store of schema 1 held pickles; it is not opened: exit 3, --fresh."""
    folder = tmp_path / "o"
    folder.mkdir()
    with sqlite3.connect(folder / "results.sqlite") as c:
        c.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        c.execute("CREATE TABLE tasks (study_hash TEXT, key TEXT, payload BLOB)")
        c.execute("INSERT INTO meta VALUES ('schema', '1')")
    study = str(write(tmp_path))
    assert main(["evaluate", study, "-q", "--resume", "-o", str(folder)]) == 3
    err = _one_error_line(capsys.readouterr().err)
    assert "earlier pressopt" in err and "pickles" in err and "--fresh" in err
    with pytest.raises(SystemExit) as e:  # a usage error: exit 2
        main(["evaluate", study, "-q", "--fresh", "--resume", "-o", str(folder)])
    assert e.value.code == 2 and "not allowed with argument" in capsys.readouterr().err
    assert main(["evaluate", study, "-q", "--fresh", "-o", str(folder)]) == 0


def test_an_edited_record_is_computed_again(tmp_path, capsys):
    """Issue item 8: an objective edited to 0.001 in the store was reused and reported as
    a change of -100 %. The record fails its checksum: a warning, and it is computed
    again; `report`, which computes nothing, says how to recompute it (exit 3)."""
    study, folder = str(write(tmp_path)), tmp_path / "o"
    assert main(["evaluate", study, "-q", "-o", str(folder)]) == 0
    with sqlite3.connect(folder / "results.sqlite") as c:
        (metrics,) = c.execute("SELECT metrics FROM tasks WHERE key = 'baseline'").fetchone()
        edited = json.loads(metrics) | {"objective": 0.001}
        c.execute("UPDATE tasks SET metrics = ? WHERE key = 'baseline'", (json.dumps(edited),))
    capsys.readouterr()
    assert main(["report", study, "-q", "-o", str(folder)]) == 3
    err = _one_error_line(capsys.readouterr().err)
    assert "the record 'baseline' is damaged" in err and "checksum" in err
    assert f"pressopt run {study} --resume -o {folder}" in err
    assert main(["evaluate", study, "-q", "--resume", "-o", str(folder)]) == 0
    out, err = capsys.readouterr()
    assert "warning: " in err and "the record 'baseline' is damaged" in err
    assert "tasks: 1 computed, 0 reused" in out
    row = read_csv(folder / "designs.csv")[0]
    assert float(row["objective [1]"]) == pytest.approx(2.0)  # not the edited 0.001


# ----- one command per output folder (issue item 2) ------------------------------------------
def test_a_folder_in_use_is_named_and_left_alone(tmp_path, capsys):
    """Issue item 2: two runs on one output folder both computed everything. The second
    says which process holds the folder and exits 4, before it opens the store."""
    from pressopt.app.folder import FolderLock

    out = tmp_path / "out"
    with FolderLock(out):
        assert main(["evaluate", str(write(tmp_path)), "-q", "-o", str(out)]) == 4
    err = _one_error_line(capsys.readouterr().err)
    assert f"{out}: in use by process {os.getpid()} (`" in err and "--wait" in err
    assert not (out / "results.sqlite").exists() and not (out / "results.json").exists()


def test_wait_runs_once_the_folder_is_free(tmp_path, capsys):
    import threading

    from pressopt.app.folder import FolderLock

    out = tmp_path / "out"
    held = FolderLock(out)
    timer = threading.Timer(0.5, held.release)
    timer.start()
    try:
        assert main(["evaluate", str(write(tmp_path)), "--wait", "-o", str(out)]) == 0
    finally:
        timer.cancel()
        held.release()
    assert f"waiting for process {os.getpid()}" in capsys.readouterr().err
    assert (out / "results.json").exists()


@pytest.mark.slow
def test_a_second_run_on_a_busy_folder_exits_4(tmp_path):
    """Two `pressopt` processes on one folder: the second names the first and exits 4 at
    once, having computed and written nothing."""
    study = write(tmp_path, TINY.replace("points = 3", "points = 36"))  # a long sweep
    out = tmp_path / "out"
    first = subprocess.Popen(
        [sys.executable, "-m", "pressopt", "pareto", str(study), "-q", "-o", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_tasks(out / "results.sqlite", "baseline", 1, first)
        second = pressopt("run", study, "-q", "-o", out)
        running = first.poll() is None
    finally:
        first.kill()
        first.wait()
    assert running, "the first run ended before the second started"
    assert second.returncode == 4, second.stderr
    assert (
        f"in use by process {first.pid} (`pressopt pareto {study} -q -o {out}`" in second.stderr
        and second.stderr.count("\n") == 1
    )
    assert "tasks:" not in second.stdout and not (out / "report.html").exists()
