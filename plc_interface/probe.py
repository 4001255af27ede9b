"""The commissioning probe: what does this Modbus device serve, and which register map fits it?

`probe(url, rig)` does what a commissioning engineer does by hand with mbpoll, in a few seconds:

1. **Scan**: which holding (FC3) and input (FC4) registers answer, from 0 to `max_address`
   (blocks of up to 125, split in halves where the device answers exception 2, so a sparse map
   costs a few requests per answering run), and whether coil 0 / discrete input 0 answer.
2. **Decode**: every answering register as uint16/int16, and every pair as float32 and int32 in
   both word orders, keeping the plausible ones (finite, not denormal, |x| < 1e7).
3. **Watch**: sample every answering register a few times at rest; counters (a PLC cycle
   counter), constants and moving values show.
4. **Move** (only with `move=True`, which the CLI asks to confirm): enable and run the drives with
   a small setpoint (`move_pct` of full scale, hoist then crowd) through the candidate map's
   holding registers, with the heartbeat, then stop; registers that follow show.
5. **Fit**: score candidate maps against what was seen: the rig's own map, every preset, and a
   map inferred from the scan (the cycle counter found, the status words before it, the measured
   values before them, their type and word order from what decodes plausibly). The best one is
   returned as a rig fragment (`[plc]` unit id and `[registers]`).

It writes nothing unless `move` is set; then it writes only the candidate map's four holding
registers and always ends with the rig's zero and the stop bit.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from planner import signal as sig
from plc_interface.link import Control, LinkError, Setpoints, Status, open_link
from plc_interface.registers import HOLDING, INPUT_MEASURED, INPUT_UINT16, TYPE_WIDTH
from plc_interface.regmap import MAX_REGISTERS_PER_READ, RegisterCodec

if TYPE_CHECKING:
    from hil.rig import Rig

TABLES = ("holding", "input")


class ProbeError(LinkError):
    """The probe cannot run against this URL (not Modbus, unreachable)."""


@dataclass
class Candidate:
    """One register map scored against the device."""

    name: str
    registers: dict  # the [registers] keys this candidate sets
    unit_id: int
    score: float = 0.0
    reasons: list[str] = field(default_factory=list)
    fits: bool = False
    unmeasured: dict[str, str] = field(default_factory=dict)  # rig key -> why the probe did not measure it
    followed: bool = False  # with --move: both speeds followed the setpoint at this map's scale


@dataclass
class ProbeResult:
    device: str
    answering: dict[str, list[tuple[int, int]]]  # table -> [(start, count)] runs that answer
    bits: dict[str, bool]  # "coils", "discrete_inputs" -> answers at address 0
    values: dict[str, dict[int, list[int]]]  # table -> address -> samples
    decoded: dict[str, dict[int, dict[str, float]]]  # table -> address -> {"float32/big": x, ...}
    counters: dict[str, list[int]]  # table -> addresses that count up
    moved: dict[str, list[int]]  # table -> addresses that changed while moving (empty without move)
    candidates: list[Candidate]
    requests: int
    elapsed_s: float

    @property
    def best(self) -> Candidate | None:
        fitting = [c for c in self.candidates if c.fits]
        return max(fitting, key=lambda c: c.score) if fitting else None

    def fragment(self) -> str:
        """The best candidate as a rig fragment (TOML), with what it is based on as comments."""
        best = self.best
        if best is None:
            return "# hil link probe: no candidate map fits this device; see the scan above\n"
        from hil.rig import dump_toml

        head = [f"# suggested by `hil link probe` for {self.device}: {best.name} (score {best.score:g})"]
        head += [f"#   {r}" for r in best.reasons]
        if best.unmeasured:
            head.append("# NOT MEASURED (check each against the PLC program before a run): "
                        + ", ".join(best.unmeasured))
        body = dump_toml({"plc": {"unit_id": best.unit_id}, "registers": best.registers}).splitlines()
        for i, line in enumerate(body):  # the note on the key's own line, where an edit happens
            key = line.split(" = ", 1)[0]
            if key in best.unmeasured and " = " in line:
                body[i] = f"{line}  # NOT MEASURED: {best.unmeasured[key]}"
        return "\n".join(head) + "\n" + "\n".join(body) + "\n"


# -- decoding -----------------------------------------------------------------------------------
def _plausible(x: float) -> bool:
    return math.isfinite(x) and (x == 0.0 or 1e-6 <= abs(x) < 1e7)


def decode_candidates(words: dict[int, int]) -> dict[int, dict[str, float]]:
    """address -> plausible readings of the register there (and of the pair starting there)."""
    out: dict[int, dict[str, float]] = {}
    for a, w in sorted(words.items()):
        d = {"uint16": float(w), "int16": float(struct.unpack(">h", struct.pack(">H", w))[0])}
        if a + 1 in words:
            for order, pair in (("big", (w, words[a + 1])), ("little", (words[a + 1], w))):
                raw = struct.pack(">HH", *pair)
                f = struct.unpack(">f", raw)[0]
                if _plausible(f):
                    d[f"float32/{order}"] = f
                d[f"int32/{order}"] = float(struct.unpack(">i", raw)[0])
        out[a] = d
    return out


def _is_counter(samples: list[int]) -> bool:
    steps = [(b - a) & 0xFFFF for a, b in zip(samples, samples[1:], strict=False)]
    return len(steps) >= 2 and all(0 < s < 5000 for s in steps)


# -- the probe ----------------------------------------------------------------------------------
class Probe:
    def __init__(self, url: str, rig: Rig, *, max_address: int = 200, budget_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        from plc_interface.modbus_link import LinkUnreachable, ModbusLink

        self.link = open_link(url, rig)
        if not isinstance(self.link, ModbusLink):
            raise ProbeError(f"{url}: the probe speaks Modbus (modbus-tcp://, modbus-rtu://), not {self.link.scheme}:")
        self.rig, self.url, self.clock = rig, url, clock
        self.max_address = max_address
        self.deadline = clock() + budget_s
        self.requests = 0
        self.link.client = self.link._make_client()
        if not self.link.client.connect():
            reason = self.link._unreachable_reason()
            self.link.close()
            raise LinkUnreachable(f"{self.link.device}: cannot connect: {reason}")

    def close(self) -> None:
        self.link.close()

    def _reader(self, table: str):
        c = self.link.client
        return c.read_holding_registers if table == "holding" else c.read_input_registers

    def _read(self, table: str, start: int, count: int) -> list[int] | None:
        """The registers, or None if the device refuses the address range (exception 2 or 3)."""
        from plc_interface.modbus_link import ModbusExceptionError

        self.requests += 1
        try:
            rr = self.link._request(f"reading {table} registers {start}..{start + count - 1}",
                                    self._reader(table), start, count=count)
        except ModbusExceptionError as exc:
            if exc.code in (2, 3):
                return None
            raise
        return list(rr.registers[:count])

    def _scan(self, table: str, start: int, count: int, found: dict[int, int]) -> None:
        if self.clock() > self.deadline:
            return
        words = self._read(table, start, count)
        if words is not None and len(words) == count:
            found.update({start + i: w for i, w in enumerate(words)})
        elif count > 1:
            half = count // 2
            self._scan(table, start, half, found)
            self._scan(table, start + half, count - half, found)

    def scan(self) -> dict[str, dict[int, int]]:
        found: dict[str, dict[int, int]] = {t: {} for t in TABLES}
        for table in TABLES:
            for start in range(0, self.max_address, MAX_REGISTERS_PER_READ):
                self._scan(table, start, min(MAX_REGISTERS_PER_READ, self.max_address - start), found[table])
        return found

    def bits(self) -> dict[str, bool]:
        from plc_interface.modbus_link import ModbusExceptionError

        out = {}
        c = self.link.client
        for name, fn in (("coils", c.read_coils), ("discrete_inputs", c.read_discrete_inputs)):
            self.requests += 1
            try:
                self.link._request(f"reading {name} 0", fn, 0, count=1)
                out[name] = True
            except ModbusExceptionError:
                out[name] = False
        return out

    def sample(self, runs: dict[str, list[tuple[int, int]]], n: int, every_s: float,
               during: Callable[[int], None] | None = None) -> dict[str, dict[int, list[int]]]:
        out: dict[str, dict[int, list[int]]] = {t: {} for t in TABLES}
        for k in range(n):
            if during is not None:
                during(k)
            for table, rr in runs.items():
                for start, count in rr:
                    words = self._read(table, start, count) or []
                    for i, w in enumerate(words):
                        out[table].setdefault(start + i, []).append(w)
            time.sleep(every_s)
        return out


def _runs(addresses) -> list[tuple[int, int]]:
    runs: list[list[int]] = []
    for a in sorted(addresses):
        if runs and runs[-1][0] + runs[-1][1] == a and runs[-1][1] < MAX_REGISTERS_PER_READ:
            runs[-1][1] += 1
        else:
            runs.append([a, 1])
    return [(s, c) for s, c in runs]


def _inferred(found: dict[str, dict[int, int]], counters: dict[str, list[int]], decoded) -> list[dict]:
    """Maps inferred from the scan: a cycle counter at c, status/fault/echo at c-3..c-1, the four
    measured values before them (one or two registers each), setpoints at the first four holding
    registers that are not feedback. Type and word order from what decodes plausibly."""
    out = []
    for table in TABLES:
        for c in counters[table]:
            if not all(a in found[table] for a in (c - 3, c - 2, c - 1)):
                continue
            for width in (2, 1):
                first = c - 3 - 4 * width
                if first < 0 or not all(a in found[table] for a in range(first, c - 3)):
                    continue
                regs: dict = {"feedback_table": table, "extra_inputs": []}
                addrs = [first + i * width for i in range(4)]
                if width == 1:
                    regs["feedback_type"] = "int16"
                else:
                    regs.update(_type_of_pairs(decoded[table], addrs))
                regs.update(dict(zip(INPUT_MEASURED, addrs, strict=True)))
                regs.update(dict(zip(INPUT_UINT16, (c - 3, c - 2, c - 1, c), strict=True)))
                fb = set(range(first, c + 1)) if table == "holding" else set()
                holding = [a for a in sorted(found["holding"]) if a not in fb][:4]
                if len(holding) == 4 and holding[3] - holding[0] == 3:
                    regs.update(dict(zip(HOLDING, holding, strict=True)))
                out.append(regs)
    return out


def _type_of_pairs(decoded: dict[int, dict[str, float]], addrs: list[int]) -> dict:
    """float32 or int32, and the word order, from the non-zero pairs: a value that decodes as a
    clean float in one order votes for it; one that is no float in either order votes for int32
    in the order that gives the smaller magnitude (a small integer's high word is 0 or 0xFFFF)."""
    votes = {("float32", "big"): 0, ("float32", "little"): 0, ("int32", "big"): 0, ("int32", "little"): 0}
    for a in addrs:
        d = decoded.get(a, {})
        if d.get("int32/big", 0.0) == 0.0:
            continue  # zero: says nothing
        floats = [o for o in ("big", "little") if d.get(f"float32/{o}", 0.0) != 0.0]
        if len(floats) == 1:
            votes[("float32", floats[0])] += 1
        elif not floats:
            order = min(("big", "little"), key=lambda o: abs(d[f"int32/{o}"]))
            votes[("int32", order)] += 1
    kind, order = max(votes, key=votes.get) if any(votes.values()) else ("float32", "big")
    return {"feedback_type": kind, "word_order": order}


def _scale_from_move(cand: Candidate, samples, moved_speed: dict[str, float]) -> bool:
    """Integer feedback: counts per rpm from the hoist speed reached during the move (the
    nearest power of ten), unless the candidate already says it. Forces keep that scale.
    True when it measured one."""
    r = cand.registers
    if r.get("feedback_type") == "float32" or not cand.name.startswith("inferred"):
        return False
    table = samples[r["feedback_table"]]
    a = r["hoist_speed_rpm"]
    words = [table.get(a + i, []) for i in range(TYPE_WIDTH[r["feedback_type"]])]
    if not all(words) or not moved_speed.get("hoist"):
        return False
    # The largest hoist reading while it moved, decoded at scale 1.
    from plc_interface.regmap import decode_value

    peak = max(abs(decode_value(list(w), r["feedback_type"], r["word_order"])) for w in zip(*words, strict=False))
    if peak <= 0:
        return False
    ratio = peak / moved_speed["hoist"]
    scale = 10.0 ** round(math.log10(ratio))
    r["feedback_scale"] = scale
    cand.reasons.append(f"integer feedback: {scale:g} counts per rpm from the move (hoist peak {peak:g} counts "
                        f"for {moved_speed['hoist']:.0f} rpm); the forces' scale is not known: check force_scale")
    return True


AT_REST = "at rest every speed reads 0 counts, which is 0 rpm at any scale"


def _mark_unmeasured(cand: Candidate, rig: Rig, samples, measured_speed_scale: bool) -> None:
    """Integer feedback: the scales the probe could not measure, and why, for the fragment.

    Without `--move` nothing the core map serves at rest carries a known physical value: the
    speeds are 0 (0 counts is 0 rpm at any scale); status word, fault code, heartbeat echo and
    cycle counter are unscaled words; what a force register reads at rest depends on where the
    dipper rests and whether the brake holds it, which the bench does not know. So a scale comes
    from the move (the speed commanded), from a preset's documentation (not measured here), or
    from the PLC program. What the probe can say is a bound: the integer must hold full scale."""
    r = cand.registers
    kind = r.get("feedback_type")
    if kind not in ("int16", "int32"):
        return
    inferred = cand.name.startswith("inferred")

    def source(key: str) -> str:
        return "" if inferred else f"{r.get(key, 0.0):g} is {cand.name}'s documented {key}; "

    if not measured_speed_scale:  # measured: the move's speeds followed at this scale
        bound = ""
        if kind == "int16":
            fs_rpm = max(rig.signal.hoist_full_scale_rpm, rig.signal.crowd_full_scale_rpm)
            bound = f"; int16 holds {fs_rpm:g} rpm full scale only up to {32767 / fs_rpm:.3g} counts per rpm"
        cand.unmeasured["feedback_scale"] = f"{source('feedback_scale')}{AT_REST} (measure it with --move){bound}"
    forces = []
    table = samples.get(r.get("feedback_table"), {})
    for name in ("hoist_force_N", "crowd_force_N"):
        words = [table.get(r.get(name, -1) + i) for i in range(TYPE_WIDTH[kind])]
        if all(words):
            from plc_interface.regmap import decode_value

            forces.append(f"{name.split('_')[0]} {decode_value([w[-1] for w in words], kind, r.get('word_order', 'big')):g} counts")
    seen = f" (last read: {', '.join(forces)})" if forces else ""
    how = source("force_scale") if r.get("force_scale", 0.0) else "0: the same as feedback_scale; "
    cand.unmeasured["force_scale"] = (f"{how}no register gives a known force: the force at rest depends on where "
                                      f"the dipper rests and whether the brake holds it{seen}")


def _score(cand: Candidate, rig: Rig, found, samples, counters, moved_speed: dict[str, float] | None) -> None:
    """Score a candidate map against the scan (and the move, if any). Fits only if every core
    register answers in the table the candidate says."""
    from hil.rig import RigError

    try:
        crig = _rig_with(cand)
    except RigError as exc:
        cand.reasons.append(f"not a valid map: {exc}")
        return
    r = crig.registers
    codec = RegisterCodec.from_rig(crig).without_extras()
    ftable = r.feedback_table
    need = {("holding", a) for _n, a, _w in r.holding_layout()}
    need |= {(ftable, a + i) for _n, a, w in r.core_feedback_layout() for i in range(w)}
    missing = sorted(a for t, a in need if a not in found[t])
    if missing:
        cand.reasons.append(f"registers {missing[:6]} do not answer")
        return
    cand.fits = True
    last = {a: s[-1] for a, s in samples[ftable].items()}
    try:
        fb = codec.decode_feedback(last)
    except LinkError:
        cand.fits = False
        return
    if r.cycle_counter in counters[ftable]:
        cand.score += 3
        cand.reasons.append(f"{ftable} {r.cycle_counter} counts up: the PLC cycle counter")
    sw = int(fb.status_word)
    # one of running and stopped, no bit beyond the documented ones (READY is set only once enabled)
    if bool(sw & Status.RUNNING) != bool(sw & Status.STOPPED) and sw < 2 * max(Status):
        cand.score += 2
        cand.reasons.append(f"{ftable} {r.status_word} = 0x{sw:04x}: a plausible status word ({', '.join(Status.names(sw))})")
    if fb.fault_code < 100:
        cand.score += 0.5
    hb = found["holding"].get(r.heartbeat)
    if hb is not None and fb.heartbeat_echo == hb and hb != 0:
        cand.score += 1
        cand.reasons.append(f"{ftable} {r.heartbeat_echo} echoes the heartbeat in holding {r.heartbeat}")
    for name in INPUT_MEASURED:
        v = getattr(fb, name)
        limit = 1e6 if name.endswith("_N") else 1e4
        if _plausible(v) and abs(v) < limit:
            cand.score += 0.5
            if v != 0.0 and r.feedback_type == "float32":
                cand.score += 0.5  # a non-zero float that decodes cleanly says the word order
        else:
            cand.score -= 1
            cand.reasons.append(f"{name} decodes to {v:g}: wrong type or word order?")
    if moved_speed is not None:
        series = _decoded_series(codec, samples[ftable])
        for drive in ("hoist", "crowd"):
            want = moved_speed.get(drive)
            speeds = [getattr(f, f"{drive}_speed_rpm") for f in series]
            peak = max(speeds, key=abs) if speeds else 0.0
            if want and abs(peak - want) <= 0.3 * want:
                cand.followed = drive == "hoist" or cand.followed
                cand.score += 3
                cand.reasons.append(f"{drive} speed followed the setpoint: {peak:.1f} rpm for {want:.0f} rpm commanded")
            elif want and len(set(speeds)) > 1:
                cand.score += 0.5
                cand.reasons.append(f"{drive} speed moved, but to {peak:.4g} rpm for {want:.0f} rpm commanded: scale?")
    cand.reasons.append(f"hoist {fb.hoist_speed_rpm:.2f} rpm {fb.hoist_force_N:.1f} N, crowd {fb.crowd_speed_rpm:.2f} rpm "
                        f"{fb.crowd_force_N:.1f} N, status 0x{sw:04x}, counter {fb.cycle_counter}")


def _decoded_series(codec: RegisterCodec, table_samples: dict[int, list[int]]) -> list:
    """The feedback decoded sample by sample (the samples of all registers are taken together)."""
    n = min((len(v) for v in table_samples.values()), default=0)
    out = []
    for k in range(n):
        try:
            out.append(codec.decode_feedback({a: v[k] for a, v in table_samples.items()}))
        except LinkError:
            return out
    return out


def _rig_with(cand: Candidate) -> Rig:
    """The default rig with the candidate's unit id and register map (RigError if it is not valid)."""
    from hil.rig import dump_toml, parse_rig

    text = dump_toml({"plc": {"unit_id": cand.unit_id}, "registers": cand.registers})
    return parse_rig(text, f"<candidate {cand.name}>")


def probe(url: str, rig: Rig, *, max_address: int = 200, move: bool = False, move_pct: float = 10.0,
          budget_s: float = 5.0, samples: int = 6, every_s: float = 0.04) -> ProbeResult:
    """Scan, decode, watch (and with `move`, move) the device at `url`; score candidate maps."""
    from hil.rig import load_rig, preset_names

    t0 = time.monotonic()
    p = Probe(url, rig, max_address=max_address, budget_s=budget_s)
    try:
        found = p.scan()
        bits = p.bits()
        answering = {t: _runs(found[t]) for t in TABLES}
        rest = p.sample(answering, samples, every_s)
        counters = {t: [a for a, s in rest[t].items() if _is_counter(s)] for t in TABLES}
        last = {t: {a: s[-1] for a, s in rest[t].items()} for t in TABLES}
        decoded = {t: decode_candidates(last[t]) for t in TABLES}

        cands: list[Candidate] = []
        given = rig.registers.model_dump(mode="json")
        cands.append(Candidate(f"the rig's map ({rig.source})", {**given, "extra_inputs": []}, rig.plc.unit_id))
        for name in preset_names():
            pr = load_rig(f"preset:{name}")
            cands.append(Candidate(f"preset:{name}", pr.registers.model_dump(mode="json"), pr.plc.unit_id))
        for i, regs in enumerate(_inferred(found, counters, decoded)):
            base = {k: v for k, v in given.items() if k not in regs}
            cands.append(Candidate(f"inferred from the scan #{i + 1}", {**base, **regs}, p.link.unit_id))
        for c in cands:
            c.unit_id = p.link.unit_id  # the unit that answered, whatever the candidate's default
        moved: dict[str, list[int]] = {t: [] for t in TABLES}
        moved_speed = None
        if move:
            for c in cands:
                _score(c, rig, found, rest, counters, None)
            fitting = [c for c in cands if c.fits]
            if fitting:
                best = max(fitting, key=lambda c: c.score)
                moving, moved_speed = _move(p, _rig_with(best), answering, move_pct, every_s)
                moved = {t: [a for a, s in moving[t].items() if len(set(s)) > 1 and a not in counters[t]]
                         for t in TABLES}
                rest = {t: {a: rest[t].get(a, []) + moving[t].get(a, []) for a in set(rest[t]) | set(moving[t])}
                        for t in TABLES}
                for c in cands:
                    c.score, c.reasons, c.fits = 0.0, [], False
        for c in cands:
            measured = moved_speed is not None and _scale_from_move(c, rest, moved_speed)
            _score(c, rig, found, rest, counters, moved_speed)
            _mark_unmeasured(c, rig, rest, measured or c.followed)
        result = ProbeResult(p.link.device, answering, bits, rest, decoded, counters, moved, cands,
                             p.requests, time.monotonic() - t0)
    finally:
        p.close()
    return result


def _move(p: Probe, crig: Rig, answering, move_pct: float, every_s: float):
    """Enable and run with a small hoist then crowd setpoint (through crig's holding map, with the
    heartbeat each sample), then the rig's zero and stop. Returns the samples and the speeds asked."""
    codec = RegisterCodec.from_rig(crig)
    z = crig.signal.zero_mA
    speeds = {d: move_pct / 100.0 * sig.full_scale_rpm(crig.signal, d) for d in ("hoist", "crowd")}
    mA = {d: float(sig.rpm_to_mA(speeds[d], sig.full_scale_rpm(crig.signal, d), crig.signal, deadband=False))
          for d in speeds}
    plan = ([Setpoints(z, z, Control.ENABLE)] * 3 + [Setpoints(mA["hoist"], z, Control.ENABLE | Control.RUN)] * 8
            + [Setpoints(z, mA["crowd"], Control.ENABLE | Control.RUN)] * 8)
    hb = [0]  # the heartbeat sent, changed every sample so that the watchdog stays quiet

    def write(sp: Setpoints) -> None:
        hb[0] = (hb[0] + 1) & 0xFFFF
        image = codec.encode_setpoints(sp, hb[0])
        for start, values in codec.image_to_blocks(image, codec.holding_runs):
            p.requests += 1
            p.link._request(f"writing holding registers {start}..{start + len(values) - 1}",
                            p.link.client.write_registers, start, values)

    try:
        samples = p.sample(answering, len(plan), every_s, during=lambda k: write(plan[k]))
    finally:
        write(Setpoints(z, z, Control.STOP))
    return samples, speeds
