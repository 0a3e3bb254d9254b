"""How a command starts: the C allocator's settings, and the imported heap frozen once it is ready."""

import os
import subprocess
import sys

import pytest

from train.runs.starting import TCACHE_COUNT, malloc_tunables

GLIBC = bool(getattr(os, "confstr_names", {}).get("CS_GNU_LIBC_VERSION")) and bool(os.confstr("CS_GNU_LIBC_VERSION"))
OURS = f"glibc.malloc.tcache_count={TCACHE_COUNT}"


def test_the_tunables_add_the_thread_cache_count_and_keep_the_others():
    assert malloc_tunables({}) == OURS
    assert malloc_tunables({"GLIBC_TUNABLES": ""}) == OURS
    assert malloc_tunables({"GLIBC_TUNABLES": "glibc.malloc.mxfast=0"}) == f"glibc.malloc.mxfast=0:{OURS}"
    # a count set already (the user's, or the re-executed process's own) is left as it is
    assert malloc_tunables({"GLIBC_TUNABLES": "glibc.malloc.tcache_count=7"}) is None
    assert malloc_tunables({"GLIBC_TUNABLES": f"glibc.malloc.mxfast=0:{OURS}"}) is None


COMMAND = ("import gc, os, sys\n"
           "print('start', os.getpid(), flush=True)\n"
           "sys.argv = ['-m']  # as while `python -m` locates the command\n"
           "import train\n"
           "from train.runs.starting import ready\n"
           "frozen = gc.get_freeze_count()\n"
           "ready()\n"
           "print('tunables', os.environ.get('GLIBC_TUNABLES'))\n"
           "print('frozen', frozen, gc.get_freeze_count() > 1000)\n")


def _run(script: str, **env: str) -> list[str]:
    environ = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES"} | env
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=environ)
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


@pytest.mark.skipif(not GLIBC, reason="glibc's tunables")
def test_a_command_reexecutes_itself_once_under_the_tunables():
    lines = _run(COMMAND)
    starts = [line for line in lines if line.startswith("start")]
    assert len(starts) == 2 and starts[0] == starts[1]  # the same process, its image replaced once
    assert f"tunables {OURS}" in lines
    assert "frozen 0 True" in lines  # nothing frozen while importing; the imported heap once ready


@pytest.mark.skipif(not GLIBC, reason="glibc's tunables")
def test_a_users_own_tunables_are_kept_and_not_reexecuted():
    lines = _run(COMMAND, GLIBC_TUNABLES="glibc.malloc.tcache_count=7")
    assert len([line for line in lines if line.startswith("start")]) == 1
    assert "tunables glibc.malloc.tcache_count=7" in lines


def test_a_library_import_neither_reexecutes_nor_freezes():
    lines = _run("import gc, os\nprint('start')\nimport train\nfrom train.runs.starting import ready\nready()\n"
                 "print('tunables', os.environ.get('GLIBC_TUNABLES'))\nprint('frozen', gc.get_freeze_count())\n")
    assert lines == ["start", "tunables None", "frozen 0"]


def test_a_commands_interpreter_options_survive_the_reexecution():
    script = "import sys\nsys.argv = ['-m']\nimport train\nprint('optimized', sys.flags.optimize)\n"
    environ = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES"}
    done = subprocess.run([sys.executable, "-O", "-c", script], capture_output=True, text=True, timeout=120,
                          env=environ)
    assert done.returncode == 0 and done.stdout.splitlines() == ["optimized 1"]
