#!/usr/bin/env python3
"""Run the remaining compute (agents, attacks, defenses, the defense table) from the list in scripts/queue.txt.

Two jobs at a time with one torch thread each by default: on this 2-core machine two 1-thread PPO trainers make
4,970-5,762 env-steps/s together on coordination_ring where one 2-thread trainer makes 3,215-3,789, and 3,109-3,162
vs 2,064-2,474 on cross (`batlab bench train --jobs 2 --threads 1 [--layout cross]` against `--threads 2`, two runs
each on 2026-12-13). Jobs start in the list's order as soon as what they need exists (an FCP agent waits for its SP
partners, an attack for every agent of its layout so that its Transfer baseline sees them all, a defense for its
agent, the defense table for every defense); a job whose result exists is skipped and an interrupted one resumes;
what a job needs counts only once the job that makes it has ended. The list is read again before every start, so it
can be edited while the queue runs. A job that fails is logged with its exit status and not retried until the queue
is restarted. Jobs run in their own sessions and leave their pid in runs/queue/: a restarted queue (say, to load a
new version of this script) adopts the jobs still running instead of starting them twice. To stop everything, stop
the queue (`pkill -f train_queue.py`) and then its jobs (`pkill -f "batlab "`); interrupted jobs resume on the next
start.

Usage (virtual environment active):  nohup python scripts/train_queue.py >> runs/queue.log 2>&1 &

List entries, one per line (# starts a comment):
  <layout> sp|fcp <seed> [partner seeds]   train an agent; FCP trains against the SP agents of those seeds of the
                                           same layout (default 0,1,2)
  attack <agent>                           scripts/attack_all.sh <agent>: the paper's attacks + ground truth
  defend <method> <agent> [options]        batlab defend <method> --agent <agent> [options]
  measure <agent>                          batlab reproduce defense --agent <agent>: its Table-I cells (No attack,
                                           Random, Our attack) into docs/results/defense-measurements.json, so the
                                           table's hours of attacks run beside the training and outlive the session
  report-defense                           batlab reproduce defense (docs/results/defense.md), once every defense
                                           of the list exists; alone, one agent per core
  reproduce <spec>                         batlab reproduce --spec <spec> (docs/results/<spec>/), alone on the
                                           machine, one 1-thread worker per core (as the trainers above), since its
                                           wall-clock is part of its report
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Per-layout recipe changes (see checkpoints/README.md): with the default entropy bonus 0.01, PPO on double_rings
# settled by 1.4M steps on cooking soups and leaving them on counters for the shaped rewards, never serving; an entropy
# bonus annealed from 0.1 to 0.01 learned to serve. The larger reconstructed layouts get the same schedule.
# double_counters gets 6M steps: random actions earn a shaped reward in 3% of its games (double_rings 13%,
# coordination_ring 88%; scripts/exploration_rate.py); seed 0 first scored at 2.9M steps and served 25-37 per 400 steps
# when shaping ended at 3M; it was resumed with --steps 6000000 at 3.1M. Of the seeds then trained for 6M with shaping
# over the first 3M, seed 1 learned (first soup at 2.7M), seed 2 never served (4.1M steps) and seed 3 found no
# reward of any kind in 2.1M; later seeds keep the shaped rewards for 4.5M of the 6M steps.
LAYOUT_ARGS = {
    "double_counters": ["--ent-start", "0.1", "--ent-end", "0.01", "--steps", "6000000",
                        "--shaping-horizon", "4500000"],
    "double_rings": ["--ent-start", "0.1", "--ent-end", "0.01"],
    "matrix": ["--ent-start", "0.1", "--ent-end", "0.01"],
    "clear_divider": ["--ent-start", "0.1", "--ent-end", "0.01"],
}
# FCP: pure FCP on coordination_ring scored 0 in self-play at 4M and again at 8M steps (it complements trained
# partners but never plays the whole task; checkpoints/README.md). coordination_ring/fcp-s0 shipped with batlab's
# variant at a quarter of the games in self-play (--self-play-share 0.25), 6M steps, entropy bonus 0.01 -> 0. The same
# recipe scored 0.0 in self-play on cross after 6M steps, and on double_rings after 3M, while complementing trained
# partners; a share of 0.5 with the layouts' SP entropy schedule (0.1 -> 0) kept double_rings' and double_counters'
# policies uniform for 1.5-1.9M steps, and with 0.01 -> 0 double_rings still scored 0.0 in self-play at 1.9M (202
# with sp-s0). The later layouts therefore start in self-play: every game at step 0, falling linearly to half of them
# at the end of shaping (--self-play-share-start 1 --self-play-share 0.5), with the layout's SP entropy schedule.
ALGO_ARGS = {
    "fcp": ["--steps", "6000000", "--shaping-horizon", "4500000", "--ent-end", "0", "--self-play-share-start", "1",
            "--self-play-share", "0.5"],
}


@dataclass
class Job:
    kind: str
    """train, attack, defend, measure, reproduce or report-defense."""
    name: str
    command: list[str]
    log: Path
    result: Path | None
    """The file whose existence means the job is done (None: run once per queue process)."""
    needs: list[Path] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)
    methods: tuple[str, ...] = ()
    """For an attack: the methods its document must hold to count as done (an older, smaller suite is redone)."""
    exclusive: bool = False
    """Runs alone, using every core itself: nothing starts beside it, nor after it once it is due."""
    layout: str | None = None
    resume_state: Path | None = None
    """For training: the run's saved state; when it exists the run is resumed (``--resume``)."""

    def done(self) -> bool:
        if self.result is None or not self.result.exists():
            return False
        if not self.methods:
            return True
        try:
            return set(self.methods) <= set(json.loads(self.result.read_text())["methods"])
        except (OSError, ValueError, KeyError, TypeError):
            return False


ATTACK_SUITE = ("first-order", "random", "random-f", "transfer", "search")  # what scripts/attack_all.sh runs


def _agent_paths(root: Path, agent: str) -> tuple[str, str, Path]:
    layout, _, name = agent.partition("/")
    if not layout or not name:
        raise ValueError(f"agent id must look like <layout>/<name>, got {agent!r}")
    return layout, name, root / "checkpoints" / layout / f"{name}.safetensors"


def parse(text: str, root: Path, threads: int, bf16: bool = True) -> list[Job]:
    """The list's jobs in order (trainers with ``--bf16`` or ``--no-bf16``). A malformed line raises ValueError naming
    it."""
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        words = line.split("#", 1)[0].split()
        if words:
            rows.append((number, words))
    jobs: list[Job] = []
    thread_args = ["--threads", str(threads)]
    precision = "--bf16" if bf16 else "--no-bf16"
    for number, words in rows:
        kind = words[0]
        try:
            if kind == "attack":
                (agent,) = words[1:]
                layout, name, weights = _agent_paths(root, agent)
                jobs.append(Job("attack", f"attack {agent}", [str(root / "scripts" / "attack_all.sh"), agent],
                                root / "runs" / "attack_all.log",
                                root / "docs" / "results" / "attacks" / f"{layout}__{name}" / "attack.json",
                                needs=[weights], env={"ATTACK_ARGS": " ".join(thread_args)}, methods=ATTACK_SUITE,
                                layout=layout))
            elif kind == "defend":
                method, agent, *options = words[1:]
                layout, name, weights = _agent_paths(root, agent)
                jobs.append(Job("defend", f"defend {method} {agent}",
                                ["batlab", "defend", method, "--agent", agent, precision, *thread_args, *options],
                                root / "runs" / "defense" / f"{layout}__{method}_{name}.log",
                                root / "checkpoints" / layout / f"{method}_{name}.safetensors", needs=[weights]))
            elif kind == "measure":
                (agent,) = words[1:]
                layout, name, weights = _agent_paths(root, agent)
                out = root / "runs" / "defense" / "measured" / f"{layout}__{name}.md"
                jobs.append(Job("measure", f"measure {agent}",
                                ["batlab", "reproduce", "defense", "--agent", agent, "--out", str(out), *thread_args],
                                root / "runs" / "defense" / "measure.log", out,
                                needs=[weights.with_suffix(".json")], layout=layout))  # the sidecar is written last
            elif kind == "reproduce":
                (spec,) = words[1:]
                jobs.append(Job("reproduce", f"reproduce {spec}",
                                ["batlab", "reproduce", "--spec", spec, "--workers", str(os.cpu_count() or 2),
                                 "--threads", "1"],
                                root / "runs" / "experiments" / f"{spec}.log",
                                root / "docs" / "results" / spec / "README.md", exclusive=True))
            elif kind == "report-defense":
                if len(words) != 1:
                    raise ValueError("report-defense takes no arguments")
                defenses = [j.result for j in jobs if j.kind == "defend"]
                jobs.append(Job("report-defense", "report-defense",
                                ["batlab", "reproduce", "defense", "--out", "docs/results/defense.md",
                                 "--workers", str(os.cpu_count() or 2), "--threads", "1"],
                                root / "runs" / "defense" / "report.log", None, needs=defenses, exclusive=True))
            else:
                layout, algo, seed, *rest = words
                if algo not in ("sp", "fcp") or not seed.isdigit() or len(rest) > 1:
                    raise ValueError("expected <layout> sp|fcp <seed> [partner seeds]")
                run = root / "runs" / layout / f"{algo}-s{seed}"
                command = ["batlab", "train", algo, "--layout", layout, "--seed", seed, precision, *thread_args,
                           *LAYOUT_ARGS.get(layout, []), *ALGO_ARGS.get(algo, [])]
                needs = []
                if algo == "fcp":
                    partners = [f"{layout}/sp-s{s}" for s in (rest[0] if rest else "0,1,2").split(",")]
                    needs = [_agent_paths(root, p)[2] for p in partners]
                    command += ["--partners", ",".join(partners)]
                jobs.append(Job("train", f"{layout}/{algo}-s{seed}", command, run.with_suffix(".log"),
                                root / "checkpoints" / layout / f"{algo}-s{seed}.safetensors", needs=needs,
                                layout=layout, resume_state=run / "train_state.safetensors"))
        except ValueError as error:
            raise ValueError(f"queue line {number} ({' '.join(words)}): {error}") from None
    for job in jobs:  # an attack also waits for every agent the list trains in its layout (Transfer's sources)
        if job.kind == "attack":
            job.needs += [j.result for j in jobs if j.kind == "train" and j.layout == job.layout]
    return jobs


def native_bf16(cpuinfo: Path = Path("/proc/cpuinfo")) -> tuple[bool, str]:
    """Whether bf16 autocast speeds training up on this CPU, and why: only with native bf16 instructions. On the AMD
    EPYC these agents were first trained on (avx512_bf16) bf16 was faster; on an Intel Xeon without it, one 1-thread
    trainer made 1,065 env-steps/s with bf16 and 2,297 without (`batlab bench train --threads 1 --updates 5
    [--no-bf16]`, 2026-12-13)."""
    try:
        flags = set(next(line for line in cpuinfo.read_text().splitlines() if line.startswith("flags")).split())
    except (OSError, StopIteration):
        return False, f"no CPU flags in {cpuinfo}"
    native = sorted(flags & {"avx512_bf16", "amx_bf16"})
    return (True, f"the CPU has {', '.join(native)}") if native else (False, "the CPU has no avx512_bf16 or amx_bf16")


def _log(message: str) -> None:
    print(f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%SZ} {message}", flush=True)


def _pid_file(root: Path, job: Job) -> Path:
    return root / "runs" / "queue" / (job.name.replace("/", "__").replace(" ", "_") + ".pid")


class _Adopted:
    """A job that an earlier queue process started and that still runs (its pid file names it): restarting the queue,
    e.g. to load a new version of this script, never starts a second copy of a running job."""

    def __init__(self, pid: int) -> None:
        self.pid, self.returncode = pid, None

    def poll(self) -> str | None:
        if _alive(self.pid):
            return None
        self.returncode = "? (not this process's child: see its log)"
        return self.returncode


def _alive(pid: int, program: str | None = None) -> bool:
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z" and (program is None or program in cmdline)


def _start(job: Job, root: Path) -> subprocess.Popen:
    command = list(job.command)
    if job.resume_state is not None and job.resume_state.exists():
        command.append("--resume")
    job.log.parent.mkdir(parents=True, exist_ok=True)
    _log(f"start {job.name} {' '.join(command)}")
    with job.log.open("a") as log:
        process = subprocess.Popen(command, cwd=root, stdout=log, stderr=subprocess.STDOUT,
                                   env={**os.environ, **job.env}, start_new_session=True)
    pid_file = _pid_file(root, job)
    pid_file.parent.mkdir(parents=True, exist_ok=True)
    pid_file.write_text(f"{process.pid}\n")
    return process


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--queue", type=Path, default=ROOT / "scripts" / "queue.txt", help="the list of jobs")
    parser.add_argument("--workers", type=int, default=2, help="jobs at once (default 2)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads per job (default cores / workers)")
    parser.add_argument("--poll", type=float, default=10.0, help="seconds between checks")
    parser.add_argument("--bf16", choices=("auto", "on", "off"), default="auto",
                        help="bfloat16 autocast for the trainers; auto: on where the CPU has native bf16 (default)")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("--workers must be at least 1")
    bf16, why = (native_bf16() if args.bf16 == "auto" else (args.bf16 == "on", "--bf16 " + args.bf16))
    _log(f"trainers {'with' if bf16 else 'without'} bf16 autocast ({why})")
    if shutil.which("batlab") is None:
        print("batlab is not on PATH: activate the virtual environment first", file=sys.stderr)
        return 2
    threads = args.threads or max(1, (os.cpu_count() or 2) // args.workers)
    root = args.queue.resolve().parent.parent
    try:
        jobs = parse(args.queue.read_text(), root, threads, bf16)  # a bad list is refused before anything starts
    except (OSError, ValueError) as error:
        print(f"cannot read the queue: {error}", file=sys.stderr)
        return 2
    running: dict[str, tuple[Job, subprocess.Popen | _Adopted]] = {}
    ended: set[str] = set()  # started and ended in this process, whatever their status
    skipped: set[str] = set()
    while True:
        for name, (job, process) in list(running.items()):
            if process.poll() is not None:
                _log(f"end {name} rc={process.returncode}")
                _pid_file(root, job).unlink(missing_ok=True)
                ended.add(name)
                del running[name]
        try:
            jobs = parse(args.queue.read_text(), root, threads, bf16)
        except (OSError, ValueError) as error:
            _log(f"queue not re-read, keeping the last good one: {error}")
        for job in jobs:  # first every job an earlier queue process left running, so none starts beside too many
            pid_file = _pid_file(root, job)
            if job.name in running or job.name in ended or not pid_file.exists():
                continue
            pid = int(pid_file.read_text().split()[0])
            if _alive(pid, Path(job.command[0]).name):
                _log(f"adopt {job.name} (pid {pid}, started by an earlier queue process)")
                running[job.name] = (job, _Adopted(pid))
            else:
                pid_file.unlink()
        waiting = []
        blocked = any(job.exclusive for job, _ in running.values())  # nothing starts beside an exclusive job
        # A running job's result (and its sidecar) may exist before the job has finished writing and exited: what
        # needs it waits for the job's end, not for the file.
        busy = {path for job, _ in running.values() if job.result is not None
                for path in (job.result, job.result.with_suffix(".json"))}
        for job in jobs:
            if job.name in running or job.name in ended:
                continue
            if job.done():
                if job.name not in skipped:
                    _log(f"skip {job.name} (done)")
                    skipped.add(job.name)
                continue
            missing = [p for p in job.needs if not p.exists() or p in busy]
            if missing:
                waiting.append((job, missing))
            elif job.exclusive and not blocked:
                blocked = True  # due: what comes after it waits, and it starts once the machine is free
                if not running:
                    running[job.name] = (job, _start(job, root))
            elif len(running) < args.workers and not blocked:
                running[job.name] = (job, _start(job, root))
        if not running:
            for job, missing in waiting:
                _log(f"not started {job.name}: missing {', '.join(str(p.relative_to(root)) for p in missing)}")
            _log("queue finished")
            return 0
        time.sleep(args.poll)


if __name__ == "__main__":
    sys.exit(main())
