"""The scheduler: one CPU, integer cycle time, event-driven, fixed-priority preemptive.

Model (every rule below is what the cycle-exact tests compute by hand):

* **Time** is an integer cycle count. The engine jumps from event to event
  (interrupt arrival, job finish, stop), so an idle CPU costs nothing to simulate.
* **Interrupts** (:class:`IrqSpec`) arrive at given cycle times (the recording's
  own sample times: jitter, drops and bursts included). A handler runs for its
  ``cycles`` (entry + body + exit) and preempts everything, including a
  non-preemptible task section; handlers do not nest: one that arrives while
  another runs starts when that one ends (tail-chained, paying full cost), in
  arrival order, ties in source order.
* **Ring buffer**: an interrupt with ``feeds`` pushes its item into a bounded
  queue of ``ring_capacity`` and releases one job of the fed task; when the queue
  is full the item is dropped and an overflow is counted. The fed task's job
  pops its item when it starts. ``ring_high_water`` is the deepest it got.
* **Tasks** (:class:`TaskSpec`): jobs queue FIFO per task; the ready task of
  highest ``priority`` runs; a release of a higher-priority task preempts a
  preemptible job at once (the releasing handler's end). A job of a
  non-preemptible task, once started, runs to its end (handlers still preempt).
* **Context switch**: ``context_switch_cycles`` are charged to a task each time
  the CPU switches to it from another task or from idle (a job's start or its
  resume after a preemption); a task that goes on with its next queued job does
  not switch; switching to idle is free. The cycles belong to the job (they are
  inside its start→finish span).
* **Costs**: a job's body cycles come from ``Workload.on_start`` when it starts
  (or ``TaskSpec.cycles``). ``Workload.on_finish`` is called at its finish and may
  release more jobs (:meth:`Engine.release`).
* **Deadlines**: a job whose finish − event exceeds its task's ``deadline_cycles``
  is a miss (task, job, event cycle, deadline cycle, finish); a job still
  unfinished past its deadline when the run ends is a miss with no finish.
  Nothing is sliced or skipped silently.
* **Stop**: :meth:`Engine.run` stops at ``stop_at`` (a power cut), leaving the
  running job's state inspectable (``running``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from pluto.runtime.errors import ConfigError

NEVER = 1 << 62
EVENT, RELEASE, REMAINING, START, CHARGED, PAYLOAD = range(6)


@dataclass(frozen=True)
class TaskSpec:
    """A task: ``priority`` (larger runs first), relative deadline, fixed cost if no callback."""

    name: str
    priority: int
    deadline_cycles: int
    preemptible: bool = True
    cycles: int = 0

    def __post_init__(self) -> None:
        if self.deadline_cycles <= 0 or self.cycles < 0:
            raise ConfigError(f"task {self.name!r}: deadline_cycles={self.deadline_cycles}, "
                              f"cycles={self.cycles}: expected deadline > 0, cycles >= 0")


@dataclass(frozen=True)
class IrqSpec:
    """An interrupt source: arrival cycles (non-decreasing), handler cycles, fed task name."""

    name: str
    times: Sequence[int]
    cycles: int
    feeds: str | None = None
    ring_capacity: int = 0


@dataclass
class Miss:
    """A deadline miss: ``finish`` is None when the job never finished in the run."""

    task: str
    job: int
    event: int
    deadline: int
    finish: int | None


@dataclass
class TaskLog:
    """Per finished job (same order): event, release, start, finish, charged cycles;
    ``body``: the body cycles of every started job (the cost model's charge)."""

    event: list[int] = field(default_factory=list)
    release: list[int] = field(default_factory=list)
    start: list[int] = field(default_factory=list)
    finish: list[int] = field(default_factory=list)
    charged: list[int] = field(default_factory=list)
    body: list[int] = field(default_factory=list)
    releases: int = 0


class Workload(Protocol):
    """What the engine calls; every method is optional in spirit (see :class:`NoWork`)."""

    def on_irq(self, engine: Engine, source: int, index: int) -> None: ...

    def on_start(self, engine: Engine, task: int, job: list[Any]) -> int: ...

    def on_finish(self, engine: Engine, task: int, job: list[Any]) -> None: ...


class NoWork:
    """A workload with fixed task costs and no logic (the scheduler alone)."""

    def __init__(self, tasks: Sequence[TaskSpec]) -> None:
        self.cycles = [t.cycles for t in tasks]

    def on_irq(self, engine: Engine, source: int, index: int) -> None:
        return None

    def on_start(self, engine: Engine, task: int, job: list[Any]) -> int:
        return self.cycles[task]

    def on_finish(self, engine: Engine, task: int, job: list[Any]) -> None:
        return None


class Engine:
    """Simulate ``tasks`` and ``irqs`` with ``workload``; see the module docstring.

    Tasks are kept sorted by priority (index 0 runs first); ``task_index`` maps
    a name to that index. ``trace=True`` also keeps every handler run
    (``irq_log``: source, arrival, start, end) and ring depth changes
    (``ring_log``: cycle, depth). Raises :class:`ConfigError` for duplicate
    priorities or names, an unknown fed task, or arrival times going backwards.
    """

    def __init__(self, tasks: Sequence[TaskSpec], irqs: Sequence[IrqSpec],
                 workload: Workload | None = None, context_switch_cycles: int = 0,
                 trace: bool = False, start_cycle: int = 0) -> None:
        self.tasks = sorted(tasks, key=lambda t: -t.priority)
        names = [t.name for t in self.tasks]
        if len(set(names)) != len(names) or len({t.priority for t in tasks}) != len(tasks):
            raise ConfigError(f"tasks {names}: names and priorities must be unique")
        self.task_index = {n: k for k, n in enumerate(names)}
        self.irqs = list(irqs)
        self.workload: Workload = workload if workload is not None else NoWork(self.tasks)
        self.cs = context_switch_cycles
        self.trace = trace
        merged: list[tuple[int, int, int]] = []
        for s, irq in enumerate(self.irqs):
            if irq.feeds is not None and irq.feeds not in self.task_index:
                raise ConfigError(f"interrupt {irq.name!r} feeds unknown task {irq.feeds!r}")
            prev = -1
            for i, t in enumerate(irq.times):
                if t < prev:
                    raise ConfigError(f"interrupt {irq.name!r}: arrival {i} at cycle {t} is "
                                      f"before arrival {i - 1} at {prev} (time went backwards)")
                prev = t
                if t >= start_cycle:
                    merged.append((t, s, i))
        merged.sort()
        self._arrivals = merged
        self._ai = 0
        self.now = start_cycle
        self.idle_cycles = 0
        self.queues: list[deque[list[Any]]] = [deque() for _ in self.tasks]
        self._mask = 0
        self._cur = -1  # task holding the CPU context; -1 idle
        self.logs = [TaskLog() for _ in self.tasks]
        self.misses: list[Miss] = []
        self.irq_counts = [0] * len(self.irqs)
        self.irq_worst = [0] * len(self.irqs)  # largest handler end − arrival, per source
        self.ring_depth = 0
        self.ring_high_water = 0
        self.ring_overflows = 0
        self.overflow_log: list[tuple[int, int]] = []  # (cycle, source index)
        self.irq_log: list[tuple[int, int, int, int]] = []
        self.ring_log: list[tuple[int, int]] = []
        self.isr_cycles = 0

    # -- releases -------------------------------------------------------------------------
    def release(self, task: int, event: int, payload: Any = None) -> None:
        """Queue a job of ``task`` (index) released now, with its ``event`` cycle."""
        self.queues[task].append([event, self.now, -1, -1, 0, payload])
        self._mask |= 1 << task
        self.logs[task].releases += 1

    @property
    def running(self) -> tuple[int, list[Any]] | None:
        """(task, job) holding the CPU context with a started job, or None."""
        c = self._cur
        if c >= 0 and self.queues[c] and self.queues[c][0][START] >= 0:
            return c, self.queues[c][0]
        return None

    # -- the loop -------------------------------------------------------------------------
    def _interrupts(self, upto: int) -> None:
        arrivals, n = self._arrivals, len(self._arrivals)
        wl, irqs = self.workload, self.irqs
        while self._ai < n and arrivals[self._ai][0] <= upto:
            t, s, i = arrivals[self._ai]
            self._ai += 1
            irq = irqs[s]
            start = self.now
            self.now = start + irq.cycles
            self.isr_cycles += irq.cycles
            self.irq_counts[s] += 1
            if self.now - t > self.irq_worst[s]:
                self.irq_worst[s] = self.now - t
            if self.trace:
                self.irq_log.append((s, t, start, self.now))
            if irq.feeds is not None:
                if self.ring_depth < irq.ring_capacity:
                    self.ring_depth += 1
                    if self.ring_depth > self.ring_high_water:
                        self.ring_high_water = self.ring_depth
                    if self.trace:
                        self.ring_log.append((self.now, self.ring_depth))
                    self.release(self.task_index[irq.feeds], t, i)
                else:
                    self.ring_overflows += 1
                    self.overflow_log.append((t, s))
            wl.on_irq(self, s, i)
            upto = self.now  # handlers that arrived meanwhile are pending: run them too

    def run(self, stop_at: int = NEVER) -> int:
        """Run until no work and no interrupt is left, or until ``stop_at``; returns ``now``."""
        arrivals, n = self._arrivals, len(self._arrivals)
        queues, logs, tasks = self.queues, self.logs, self.tasks
        fed = {self.task_index[i.feeds] for i in self.irqs if i.feeds is not None}
        nonpre = [not t.preemptible for t in tasks]
        deadlines = [t.deadline_cycles for t in tasks]
        wl, cs = self.workload, self.cs
        while True:
            nxt = arrivals[self._ai][0] if self._ai < n else NEVER
            now = self.now
            if self._mask == 0:
                if nxt >= NEVER or nxt > stop_at:
                    if stop_at < NEVER:
                        self.idle_cycles += max(stop_at - now, 0)
                        self.now = max(stop_at, now)
                    break
                if nxt > now:
                    self.idle_cycles += nxt - now
                    self.now = nxt
                self._cur = -1
                self._interrupts(self.now)
                continue
            mask = self._mask
            ti = (mask & -mask).bit_length() - 1
            cur = self._cur
            if cur >= 0 and cur != ti and nonpre[cur] and queues[cur] \
                    and queues[cur][0][START] >= 0:
                ti = cur  # a started non-preemptible job keeps the CPU
            job = queues[ti][0]
            if job[START] < 0:
                job[START] = now
                if ti in fed:
                    self.ring_depth -= 1
                    if self.trace:
                        self.ring_log.append((now, self.ring_depth))
                body = wl.on_start(self, ti, job)
                logs[ti].body.append(body)
                job[REMAINING] = body + (cs if ti != cur else 0)
                job[CHARGED] = job[REMAINING]
            elif ti != cur:
                job[REMAINING] += cs
                job[CHARGED] += cs
            self._cur = ti
            end = now + job[REMAINING]
            if end <= nxt and end <= stop_at:
                self.now = end
                job[REMAINING] = 0
                q = queues[ti]
                q.popleft()
                if not q:
                    self._mask &= ~(1 << ti)
                log = logs[ti]
                log.event.append(job[EVENT])
                log.release.append(job[RELEASE])
                log.start.append(job[START])
                log.finish.append(end)
                log.charged.append(job[CHARGED])
                if end - job[EVENT] > deadlines[ti]:
                    self.misses.append(Miss(tasks[ti].name, len(log.finish) - 1, job[EVENT],
                                            job[EVENT] + deadlines[ti], end))
                wl.on_finish(self, ti, job)
            elif nxt <= stop_at:
                job[REMAINING] -= nxt - now
                self.now = nxt
                self._interrupts(nxt)
            else:
                job[REMAINING] -= stop_at - now
                self.now = stop_at
                break
        return self.now

    def close(self) -> None:
        """Record misses of jobs still queued past their deadline at ``now`` (end of run)."""
        for ti, q in enumerate(self.queues):
            d = self.tasks[ti].deadline_cycles
            done = len(self.logs[ti].finish)
            for k, job in enumerate(q):
                if job[EVENT] + d < self.now:
                    self.misses.append(Miss(self.tasks[ti].name, done + k, job[EVENT],
                                            job[EVENT] + d, None))
