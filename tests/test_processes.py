"""Child processes end with their parent, and two processes building one cache agree:

- ``kill -9`` of a process running the training pool (``workers.worker_pool``, the pool ``TrainingPool`` uses,
  with its initializer) or the Panda planner (``planner.plan_many``'s forked children): within 10 s none of its
  children is alive. (The jobs here sleep instead of training or planning: what is tested is the processes'
  lifetime. A real training killed the same way: ``test_slalom_robustness.py::
  test_kill_9_of_the_main_process_leaves_no_worker_training``; a training killed between checkpoints resumes bit
  for bit: ``test_learned.py::test_critic_resume_is_bit_identical`` (crashed), and a plain rerun resumes an
  unfinished model: ``test_slalom_robustness.py::test_an_interrupted_model_resumes_on_a_plain_rerun_bit_identically``.)
- ``die_with_parent`` without the kernel's signal (the portable fallback, a thread polling the parent's pid) ends
  the child too.
- two processes building the same data cache (``cache.cached``) at once both finish, with the same file, and no
  temporary file is left. (A second training in the same model directory is refused:
  ``test_robustness.py::test_a_second_training_in_the_same_directory_is_refused``; two problem fetches at once:
  ``test_panda_problems.py``.)
"""
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc and ps --ppid")


def _children(pid: int) -> list:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    try:
        return not stat.read_text().split(") ")[1].startswith("Z")      # a zombie has ended
    except (FileNotFoundError, IndexError):
        return False


def _kill_parent_then_wait(script: str, markers: Path, n: int, startup: float = 120) -> None:
    """Run ``script``, wait until ``n`` children have written their pid under ``markers``, SIGKILL the script,
    and check that within 10 s none of its children is alive."""
    markers.mkdir()
    err = markers.parent / "stderr.txt"
    with open(err, "wb") as fh:
        p = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=fh,
                             env={**os.environ, "SETTLING_PROGRESS": "off"})
    pids = set()
    try:
        deadline = time.monotonic() + startup          # a safety net only: imports on a loaded machine
        while len(list(markers.glob("*"))) < n and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(list(markers.glob("*"))) >= n, f"the children never started: {err.read_text()[-400:]}"
        pids = {int(m.name) for m in markers.glob("*")} | set(_children(p.pid))
        assert all(_alive(c) for c in {int(m.name) for m in markers.glob("*")})
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(_alive(c) for c in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [c for c in pids if _alive(c)], "a child outlived its parent by 10 s"
    finally:
        if p.poll() is None:
            p.kill()
        for c in pids | set(_children(p.pid)):         # nothing of a failed test lives on
            if _alive(c):
                os.kill(c, signal.SIGKILL)


@linux_only
def test_kill_9_of_the_training_pools_parent_leaves_no_worker(tmp_path):
    script = textwrap.dedent(f"""
        import os, time
        from pathlib import Path
        from settling.learning.workers import worker_pool
        pool = worker_pool(2)
        jobs = [pool.submit(exec, "from pathlib import Path; import os, time; "
                            "Path({str(tmp_path / 'pids')!r}, str(os.getpid())).touch(); time.sleep(120)", {{}})
                for _ in range(2)]
        time.sleep(120)
    """)
    _kill_parent_then_wait(script, tmp_path / "pids", 2)


@linux_only
def test_kill_9_of_the_planners_parent_leaves_no_planner(tmp_path):
    pytest.importorskip("pybullet")
    pytest.importorskip("ompl")
    fixtures = ROOT / "tests" / "fixtures" / "panda"
    script = textwrap.dedent(f"""
        import os, time
        from pathlib import Path
        from settling.tasks.panda import planner, problems as P

        def plan(self, *args, **kwargs):             # a plan that never ends, in each forked child
            Path({str(tmp_path / 'pids')!r}, str(os.getpid())).touch()
            time.sleep(120)

        planner.Planner.plan = plan
        prob = P.load_problem({str(fixtures)!r}, "cage", 1)
        planner.plan_many([prob, prob], planner.PlannerConfig(workers=2), waypoints=16, seed=0)
    """)
    _kill_parent_then_wait(script, tmp_path / "pids", 2)


def _orphan_with_the_fallback(marker):
    """A child whose own child uses only the polling fallback; this middle process then exits."""
    import settling.processes as processes
    ctx = mp.get_context("fork")
    me = os.getpid()

    def grandchild():
        processes._prctl = lambda: False            # as where the kernel has no parent-death signal
        processes.die_with_parent(me)
        Path(marker).write_text(str(os.getpid()))
        time.sleep(60)
        os._exit(0)

    ctx.Process(target=grandchild).start()
    while not Path(marker).exists():
        time.sleep(0.05)
    os._exit(0)                                     # the grandchild's parent dies


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_the_polling_fallback_ends_a_child_whose_parent_died(tmp_path):
    marker = tmp_path / "pid"
    middle = mp.get_context("fork").Process(target=_orphan_with_the_fallback, args=(str(marker),))
    middle.start()
    middle.join(30)
    pid = int(marker.read_text())
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pid)


SPEC = {"kind": "test", "n": 7}


def _build_cache(path, start):
    from settling.cache import cached
    while time.time() < start:                       # both builders start together
        time.sleep(0.001)

    def build():
        time.sleep(0.3)                              # both are building at once
        g = torch.Generator().manual_seed(0)
        return {"x": torch.randn(1000, generator=g), "n": 7}

    cached(path, SPEC, build, key="task.cache_dir")


def test_two_processes_building_one_cache_finish_with_the_same_file(tmp_path):
    from settling.cache import cached
    path = tmp_path / "cache" / "data.pt"
    ctx = mp.get_context("fork")
    start = time.time() + 1
    procs = [ctx.Process(target=_build_cache, args=(path, start)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    assert [p.name for p in path.parent.iterdir()] == ["data.pt"]      # no temporary file left
    _build_cache(tmp_path / "serial" / "data.pt", 0)                   # the same build, alone
    assert path.read_bytes() == (tmp_path / "serial" / "data.pt").read_bytes()
    data = cached(path, SPEC, lambda: pytest.fail("a valid cache was rebuilt"))
    assert data["n"] == 7
