"""The machinery of the one-command recipes (experiments/*/bundled.py): a list of steps, each a shell
command with the file it leaves behind when it has finished.

A step whose file exists is skipped, so rerunning a recipe in the same workdir goes on where it
stopped; a training step that was killed resumes from its own checkpoint when it is run again.
`--dry-run` prints every step, whether it is done, and its command, and runs nothing.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = [sys.executable]
FISHJAX = [sys.executable, "-m", "fishjax.cli"]


@dataclass
class Step:
    """One step: `cmd` (argv) or `fn` (a Python callable, for copies), done once `output` exists (or,
    with `finished`, once it says so of `output`)."""

    name: str
    output: Path
    cmd: list[str] | None = None
    fn: Callable[[], None] | None = None
    what: str = ""  # one line for --dry-run
    after: list[str] = field(default_factory=list)  # names of the steps this one needs (for --jobs)
    finished: Callable[[Path], bool] | None = None
    log: Path | None = None  # the command's output goes here instead of the terminal
    here: bool = False  # run with this checkout's fishjax even when the recipe runs with another's (`--code`)

    def done(self) -> bool:
        return self.output.exists() and (self.finished is None or self.finished(self.output))

    def shown(self) -> str:
        if self.cmd is None:
            return self.what
        argv = ["python" if a == sys.executable else a for a in self.cmd]
        if argv[:3] == ["python", "-m", "fishjax.cli"]:
            argv = ["fishjax", *argv[3:]]
        return shlex.join([_short(a) for a in argv])


def _short(arg: str) -> str:
    """A path under the current folder relative to it; anything else as it is."""
    try:
        return str(Path(arg).relative_to(Path.cwd())) if arg.startswith("/") else arg
    except ValueError:
        return arg


def copy(src: Path, dst: Path) -> Callable[[], None]:
    def fn():
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(dst.name + ".part")
        shutil.copyfile(src, tmp)
        tmp.replace(dst)  # the output appears whole or not at all

    return fn


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def compare(made: dict[Path, Path]) -> None:
    """Print, for each artefact made, whether its bytes equal the bundled file's."""
    for out, bundled in made.items():
        if out.exists() and bundled.exists():
            same = sha256(out) == sha256(bundled)
            print(f"{out}: {'byte-identical to' if same else 'differs from'} {os.path.relpath(bundled, ROOT)}")


def code_env(code: str | Path | None) -> dict | None:
    """The environment for running the steps with the fishjax of another checkout (`--code DIR`, e.g.
    `git archive` of the commit a bundled file was made with): DIR first on PYTHONPATH, and the
    commands run in DIR, since `python -m` and `-c` put the working folder before PYTHONPATH.
    None: this checkout's fishjax, the commands run in the repository's root."""
    if code is None:
        return None
    code = Path(code).resolve()
    if not (code / "fishjax" / "__init__.py").is_file():
        raise SystemExit(f"--code {code}: no fishjax package there (a checkout of the repository is expected)")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(code), *filter(None, [env.get("PYTHONPATH")])])
    env["FISHJAX_RECIPE_CWD"] = str(code)
    return env


def run(steps: list[Step], dry_run: bool, until: str | None = None, jobs: int = 1, env: dict | None = None) -> int:
    """Run the steps not done yet, in order; with `jobs` > 1, up to that many at once, each as soon
    as the steps it names in `after` have finished.  `env`: the commands' environment (`code_env`)."""
    names = [s.name for s in steps]
    if until is not None:
        if until not in names:
            raise SystemExit(f"--until {until!r} is not a step; steps: {', '.join(names)}")
        steps = steps[: names.index(until) + 1]
    if dry_run:
        if env is not None:
            print(f"(every command below runs with PYTHONPATH={env['PYTHONPATH']})")
        for s in steps:
            here = " (this checkout's fishjax)" if env is not None and s.here else ""
            print(f"[{'done' if s.done() else 'todo'}] {s.name}{here}: {s.shown()}")
            if s.cmd is not None and s.what:
                print(f"       {s.what}")
            print(f"       -> {_short(str(s.output))}")
        return 0
    finished = {s.name for s in steps if s.done()}
    for s in steps:
        if s.name in finished:
            print(f"[done] {s.name}: {s.output}", flush=True)
    todo = [s for s in steps if s.name not in finished]
    running: dict[str, tuple[Step, subprocess.Popen, float]] = {}
    while todo or running:
        for s in list(todo):  # start what may start
            if len(running) >= max(jobs, 1) or (jobs <= 1 and s is not todo[0]):
                break
            if not all(a in finished for a in s.after):
                continue
            todo.remove(s)
            print(f"[run ] {s.name}: {s.shown()}", flush=True)
            if s.cmd is None:
                s.fn()
                finished.add(s.name)
            else:
                out = None
                if s.log is not None:
                    s.log.parent.mkdir(parents=True, exist_ok=True)
                    out = open(s.log, "a")
                    print(f"       output: {s.log}", flush=True)
                step_env = None if s.here else env
                running[s.name] = (
                    s,
                    subprocess.Popen(
                        s.cmd,
                        cwd=(step_env or {}).get("FISHJAX_RECIPE_CWD", ROOT),
                        stdout=out,
                        stderr=out,
                        env=step_env,
                    ),
                    time.time(),
                )
        if not running:
            if todo and not any(all(a in finished for a in s.after) for s in todo):
                raise SystemExit(f"steps whose inputs are missing: {[s.name for s in todo]}")
            continue
        time.sleep(0.5)
        for name, (s, proc, t0) in list(running.items()):
            if proc.poll() is None:
                continue
            del running[name]
            if proc.returncode != 0 or not s.done():
                for _, other, _ in running.values():
                    other.wait()
                raise SystemExit(
                    f"step {s.name} failed (exit {proc.returncode}); run the same command "
                    f"again to go on from where it stopped"
                )
            print(f"[ok  ] {s.name} in {(time.time() - t0) / 60:.1f} min", flush=True)
            finished.add(name)
    return 0
