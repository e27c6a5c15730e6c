"""Per-instruction cycle tables of the Cortex-M4 and Cortex-M7, and the costing of a trace.

The emulator (:mod:`pluto.export.emulate`) records which basic blocks ran and
how often; this module decodes each block once with capstone, puts every
instruction in a class (:func:`classify`) and charges it from the core's
table. Memory is taken as zero-wait-state (code and data in TCM or a flash
accelerator that always hits) unless a profile adds ``wait_states`` per
load/store.

**Cortex-M4** (ARM DDI 0439, Cortex-M4 TRM, table 3-1 "instruction set
summary"): data processing, shifts, extends (including ``SXTB16``),
bit-field ops, ``MOVW``/``MOVT`` 1 cycle; ``MUL``/``MLA``/``MLS``, long
multiplies (``SMULL``, ``SMLAL``, ``UMULL``, ``UMLAL``) and the DSP MACs
(``SMLAD``, ``SMLABB``, …) 1; single loads 2, and 1 when pipelined after
another single load or store (the TRM's "neighboring load and store single
instructions can pipeline"); single stores 1 (write buffer) — *approximation*:
the TRM gives 2 for a store that cannot use the buffer; ``LDRD``/``STRD``
1 + 2; ``LDM``/``STM``/``PUSH``/``POP`` 1 + N registers; branches 1, plus
P = 2 for a taken branch or any write to PC — *approximation*: the TRM's P
is 1–3 depending on the target's alignment and width; ``SDIV``/``UDIV`` 7 —
*approximation* of the TRM's 2–12 (data-dependent early termination); ``IT``
1 (the TRM lets it fold into a preceding 16-bit instruction: an upper bound);
FPU arithmetic 1, ``VMLA`` 3, ``VDIV``/``VSQRT`` 14, FP loads/stores 2.

**Cortex-M7** (ARM DDI 0489, Cortex-M7 TRM; ARM publishes no full cycle
table for it, so *every M7 figure is an approximation* of its documented
pipeline): six stages, in-order dual issue; an instruction costs 1 issue
cycle and pairs with the one before it (0 cycles) when neither is a
multiple load/store, divide or FP op, at most one of the two touches memory
and at most one multiplies, the first is not a branch, and the second reads
no register the first writes; a single load (data in TCM) has a 2-cycle
result latency, so an instruction that uses the loaded register next stalls
1 cycle; ``LDM``/``STM``/``PUSH``/``POP`` 1 + ⌈N/2⌉ (64-bit TCM port);
``LDRD``/``STRD`` 1; a taken branch costs 1 more cycle (predicted by the
branch target cache; mispredictions, about 8 cycles, are not modelled);
divide 7 as above.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

CORES = ("cortex-m4", "cortex-m7")
CLASSES = ("alu", "multiply", "load", "store", "load_multiple", "store_multiple", "branch",
           "divide", "fpu", "it")
CONDITIONS = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt",
              "gt", "le", "al")
M4_TAKEN_BRANCH_P = 2
DIVIDE_CYCLES = 7
_MUL = ("mul", "mla", "mls", "smul", "umul", "smla", "umla", "smls", "smmul", "smmla", "smmls",
        "smuad", "smusd", "umaal")
_BRANCH = {"b", "bl", "blx", "bx", "cbz", "cbnz", "tbb", "tbh"}


def _base(mnemonic: str) -> str:
    """Mnemonic without width qualifier (``.w``/``.n``) and without a condition suffix."""
    m = mnemonic.lower().split(".")[0]
    if m in _BRANCH:
        return m
    for stem in ("bl", "bx", "b"):
        if m.startswith(stem) and m[len(stem):] in CONDITIONS:
            return stem
    return m


def classify(mnemonic: str, op_str: str = "") -> str:
    """The class (one of :data:`CLASSES`) of one instruction as capstone prints it."""
    m = _base(mnemonic)
    if m in _BRANCH:
        return "branch"
    if m.startswith("it") and set(m[2:]) <= {"t", "e"}:
        return "it"
    if m.startswith("v"):
        return "fpu"
    if m.startswith(("ldm", "pop")):
        return "load_multiple"
    if m.startswith(("stm", "push")):
        return "store_multiple"
    if m.startswith("ldr"):
        return "load"
    if m.startswith("str"):
        return "store"
    if m.startswith(("sdiv", "udiv")):
        return "divide"
    if m.startswith(_MUL):
        return "multiply"
    return "alu"


def register_count(op_str: str) -> int:
    """Registers in a ``{r4, r5, lr}`` / ``{r4-r7}`` list (1 if there is none)."""
    inside = re.search(r"\{([^}]*)\}", op_str)
    if not inside:
        return 1
    n = 0
    for part in inside.group(1).split(","):
        span = re.fullmatch(r"\s*[rd](\d+)\s*-\s*[rd](\d+)\s*", part)
        n += int(span.group(2)) - int(span.group(1)) + 1 if span else 1
    return n


@dataclass(frozen=True)
class Insn:
    """One decoded instruction: class, registers it reads and writes, whether it writes PC."""

    address: int
    size: int
    mnemonic: str
    op_str: str
    cls: str
    reads: frozenset[str]
    writes: frozenset[str]
    registers: int

    @property
    def writes_pc(self) -> bool:
        return self.cls == "branch" or "pc" in self.writes


def decode(code: bytes, address: int) -> list[Insn]:
    """Decode Thumb-2 ``code`` at ``address`` (capstone, M-profile) into :class:`Insn` s."""
    import capstone

    md = _disassembler()
    out = []
    for i in md.disasm(code, address):
        try:
            r, w = i.regs_access()
            reads = frozenset(i.reg_name(x) for x in r)
            writes = frozenset(i.reg_name(x) for x in w)
        except capstone.CsError:
            reads = writes = frozenset()
        out.append(Insn(i.address, i.size, i.mnemonic, i.op_str,
                        classify(i.mnemonic, i.op_str), reads, writes,
                        register_count(i.op_str)))
    return out


_MD: list[Any] = []


def _disassembler() -> Any:
    import capstone

    if not _MD:
        md = capstone.Cs(capstone.CS_ARCH_ARM, capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
        md.detail = True
        _MD.append(md)
    return _MD[0]


def _m4_cost(insn: Insn, prev: Insn | None, wait: int) -> int:
    c = insn.cls
    if c in ("load", "store"):
        if insn.mnemonic.lower().startswith(("ldrd", "strd")):
            return 3 + 2 * wait
        if c == "store":
            return 1 + wait
        pipelined = prev is not None and prev.cls in ("load", "store")
        return (1 if pipelined else 2) + wait
    if c in ("load_multiple", "store_multiple"):
        return 1 + insn.registers * (1 + wait)
    if c == "divide":
        return DIVIDE_CYCLES
    if c == "fpu":
        m = _base(insn.mnemonic)
        if m.startswith(("vdiv", "vsqrt")):
            return 14
        if m.startswith(("vmla", "vmls", "vnmla", "vnmls")):
            return 3
        if m.startswith(("vldr", "vstr")):
            return 2 + wait
        if m.startswith(("vpush", "vpop", "vldm", "vstm")):
            return 1 + insn.registers * (1 + wait)
        return 1
    return 1


def _m7_pairs(a: Insn, b: Insn) -> bool:
    solo = ("load_multiple", "store_multiple", "divide", "fpu", "it")
    if a.cls in solo or b.cls in solo or a.writes_pc:
        return False
    mem = ("load", "store")
    if a.cls in mem and b.cls in mem:
        return False
    if a.cls == "multiply" and b.cls == "multiply":
        return False
    return not (a.writes - {"sp"}) & b.reads


def _m7_cost(insn: Insn, prev: Insn | None, paired_prev: bool, wait: int) -> tuple[int, bool]:
    """(cycles, paired) of ``insn`` after ``prev`` (which was itself paired if ``paired_prev``)."""
    c = insn.cls
    stall = int(prev is not None and prev.cls == "load" and bool(prev.writes & insn.reads))
    if c in ("load_multiple", "store_multiple"):
        return 1 + -(-insn.registers // 2) * (1 + wait) + stall, False
    if c == "divide":
        return DIVIDE_CYCLES + stall, False
    if c == "fpu":
        m = _base(insn.mnemonic)
        return (14 if m.startswith(("vdiv", "vsqrt")) else 1) + stall, False
    mem_wait = wait if c in ("load", "store") else 0
    if prev is not None and not paired_prev and not stall and _m7_pairs(prev, insn):
        return mem_wait, True
    return 1 + mem_wait + stall, False


@dataclass(frozen=True)
class BlockCost:
    """Static cost of one basic block on one core: cycles and instructions per class."""

    instructions: int
    cycles: int
    per_class: dict[str, tuple[int, int]]  # class → (instructions, cycles)
    ends_in_branch: bool
    end: int  # address after the block's last instruction


def block_cost(insns: list[Insn], core: str, wait_states: int = 0) -> BlockCost:
    """Cycles of ``insns`` run straight through (taken-branch penalty not included)."""
    if core not in CORES:
        raise ValueError(f"core {core!r}: expected one of {CORES}")
    per: dict[str, list[int]] = {}
    total = 0
    prev: Insn | None = None
    paired = False
    for insn in insns:
        if core == "cortex-m4":
            cyc = _m4_cost(insn, prev, wait_states)
        else:
            cyc, paired = _m7_cost(insn, prev, paired, wait_states)
        slot = per.setdefault(insn.cls, [0, 0])
        slot[0] += 1
        slot[1] += cyc
        total += cyc
        prev = insn
    last = insns[-1] if insns else None
    end = insns[-1].address + insns[-1].size if insns else 0
    return BlockCost(len(insns), total, {k: (v[0], v[1]) for k, v in per.items()},
                     bool(last and last.writes_pc), end)


def taken_penalty(core: str) -> int:
    """Extra cycles of a taken branch (or any write to PC) on ``core``."""
    return M4_TAKEN_BRANCH_P if core == "cortex-m4" else 1


def empty_breakdown() -> dict[str, list[int]]:
    return {c: [0, 0] for c in CLASSES}


def merge(into: dict[str, list[int]], part: dict[str, tuple[int, int]], times: int) -> None:
    """Add ``times`` × ``part`` (class → (instructions, cycles)) into ``into``."""
    for cls, (n, c) in part.items():
        into[cls][0] += n * times
        into[cls][1] += c * times
