"""Encode and decode the register map: Setpoints/Feedback <-> 16-bit register values.

One codec serves both ends of the wire: the Modbus link (bench side) and the emulated PLC and
the `fmu:` link (PLC side), so the two cannot disagree on word order or scaling. float32 and
int32 take two registers; "big" word order puts the high word at the lower address (what most
PLCs and `mbpoll -B` call big-endian), "little" swaps the two words. Bytes inside a register are
always big-endian, as the Modbus specification fixes them.

Setpoint currents go through planner/signal.py (microamps or analog-output counts); nothing here
scales rpm or mA on its own.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

from planner import signal as sig
from planner.params import Signal
from plc_interface.link import Feedback, LinkError, Setpoints
from plc_interface.registers import INPUT_MEASURED, INPUT_UINT16, Plc, RegisterMap

if TYPE_CHECKING:
    from hil.rig import Rig

MAX_REGISTERS_PER_READ = 125  # Modbus PDU limit of function codes 3 and 4
MAX_REGISTERS_PER_WRITE = 123  # limit of function code 16


class SetpointOutOfRange(LinkError, ValueError):
    """A setpoint the link refuses to send (NaN, negative, above plc.setpoint_max_mA)."""


class RegisterDecodeError(LinkError):
    """Register values that do not decode (wrong count from the device)."""


def _runs(layout: list[tuple[str, int, int]]) -> list[tuple[int, int]]:
    """Contiguous (start, count) runs covering a layout, each within one Modbus request."""
    runs: list[list[int]] = []
    for _name, start, width in layout:
        if runs and runs[-1][0] + runs[-1][1] == start and runs[-1][1] + width <= MAX_REGISTERS_PER_READ:
            runs[-1][1] += width
        else:
            runs.append([start, width])
    return [(s, c) for s, c in runs]


def _words_to_bytes(words: list[int], word_order: str) -> bytes:
    if word_order == "little":
        words = list(reversed(words))
    return b"".join(struct.pack(">H", w & 0xFFFF) for w in words)


def _bytes_to_words(data: bytes, word_order: str) -> list[int]:
    words = [int.from_bytes(data[i : i + 2], "big") for i in range(0, len(data), 2)]
    return list(reversed(words)) if word_order == "little" else words


def encode_value(value: float, kind: str, word_order: str, scale: float = 1.0) -> list[int]:
    """One value -> its registers. Integer kinds carry round(value * scale), saturated."""
    if kind == "float32":
        return _bytes_to_words(struct.pack(">f", float(value)), word_order)
    if not math.isfinite(value):
        value = 0.0
    n = round(float(value) * scale)
    if kind == "int32":
        n = max(-(2**31), min(2**31 - 1, n))
        return _bytes_to_words(struct.pack(">i", n), word_order)
    if kind == "int16":
        n = max(-(2**15), min(2**15 - 1, n))
        return [n & 0xFFFF]
    if kind == "uint16":
        return [max(0, min(0xFFFF, n))]
    raise ValueError(f"unknown register type {kind!r}")


def decode_value(words: list[int], kind: str, word_order: str, scale: float = 1.0) -> float:
    """Registers -> one value (the inverse of encode_value)."""
    if kind == "float32":
        return struct.unpack(">f", _words_to_bytes(list(words), word_order))[0]
    if kind == "int32":
        return struct.unpack(">i", _words_to_bytes(list(words), word_order))[0] / scale
    if kind == "int16":
        return struct.unpack(">h", struct.pack(">H", words[0] & 0xFFFF))[0] / scale
    if kind == "uint16":
        return float(words[0])
    raise ValueError(f"unknown register type {kind!r}")


@dataclass(frozen=True)
class RegisterCodec:
    """The register map of one rig, as an encoder/decoder of register images.

    A register image is a dict {address: 16-bit value}; `holding_runs`/`input_runs` say which
    contiguous blocks a client writes and reads (one request each).
    """

    registers: RegisterMap
    signal: Signal
    plc: Plc

    @classmethod
    def from_rig(cls, rig: Rig) -> RegisterCodec:
        return cls(rig.registers, rig.signal, rig.plc)

    # -- layout (the register map is frozen: computed once, not per request) --------------------
    @cached_property
    def holding_runs(self) -> list[tuple[int, int]]:
        return _runs(self.registers.holding_layout())

    @cached_property
    def input_runs(self) -> list[tuple[int, int]]:
        """Runs of the feedback registers (input, or holding with feedback_table = "holding")."""
        return _runs(self.registers.input_layout())

    @cached_property
    def extra_runs(self) -> list[tuple[int, int]]:
        return _runs(self.registers.extra_layout())

    def without_extras(self) -> RegisterCodec:
        """The codec of the core map alone (for a PLC that does not serve the extras)."""
        return RegisterCodec(self.registers.without_extras(), self.signal, self.plc)

    # -- setpoints ----------------------------------------------------------------------------
    def check_setpoints(self, sp: Setpoints) -> None:
        """Refuse setpoints the wire cannot carry or the PLC would refuse (names the value)."""
        for name, mA in (("hoist", sp.hoist_setpoint_mA), ("crowd", sp.crowd_setpoint_mA)):
            if not math.isfinite(mA) or mA < 0.0 or mA > self.plc.setpoint_max_mA:
                raise SetpointOutOfRange(
                    f"{name} setpoint {mA!r} mA is outside 0..{self.plc.setpoint_max_mA} mA "
                    "(plc.setpoint_max_mA); not sent"
                )
        if not 0 <= int(sp.control_word) <= 0xFFFF:
            raise SetpointOutOfRange(f"control word {sp.control_word!r} does not fit 16 bits")

    def setpoint_to_register(self, current_mA: float) -> int:
        if self.registers.setpoint_unit == "counts":
            return int(sig.mA_to_counts(current_mA, self.signal))
        return int(sig.mA_to_uA(current_mA))

    def register_to_setpoint_mA(self, value: int) -> float:
        if self.registers.setpoint_unit == "counts":
            return float(sig.counts_to_mA(value, self.signal))
        return float(sig.uA_to_mA(value))

    def setpoint_register_max(self) -> int:
        """Largest setpoint register value the PLC accepts (plc.setpoint_max_mA)."""
        if self.registers.setpoint_unit == "counts":
            return self.signal.counts_full_scale
        return int(round(self.plc.setpoint_max_mA * 1000.0))

    def encode_setpoints(self, sp: Setpoints, heartbeat: int) -> dict[int, int]:
        """Setpoints + heartbeat -> holding-register image (checks the range first)."""
        self.check_setpoints(sp)
        r = self.registers
        return {
            r.hoist_setpoint_uA: self.setpoint_to_register(sp.hoist_setpoint_mA),
            r.crowd_setpoint_uA: self.setpoint_to_register(sp.crowd_setpoint_mA),
            r.control_word: int(sp.control_word) & 0xFFFF,
            r.heartbeat: int(heartbeat) & 0xFFFF,
        }

    def decode_setpoints(self, image: dict[int, int]) -> tuple[Setpoints, int]:
        """Holding-register image -> (Setpoints, heartbeat)."""
        r = self.registers
        try:
            sp = Setpoints(
                self.register_to_setpoint_mA(image[r.hoist_setpoint_uA]),
                self.register_to_setpoint_mA(image[r.crowd_setpoint_uA]),
                int(image[r.control_word]),
            )
            return sp, int(image[r.heartbeat])
        except KeyError as exc:
            raise RegisterDecodeError(f"holding register {exc.args[0]} missing from the device's answer") from None

    # -- feedback -----------------------------------------------------------------------------
    def encode_feedback(self, fb: Feedback) -> dict[int, int]:
        """Feedback -> input-register image (extras from fb.extra, 0.0 when absent)."""
        r = self.registers
        image: dict[int, int] = {}

        def put(addr: int, words: list[int]) -> None:
            for i, w in enumerate(words):
                image[addr + i] = w

        for name in INPUT_MEASURED:
            put(getattr(r, name), encode_value(getattr(fb, name), r.feedback_type, r.word_order, r.scale_of(name)))
        for name in INPUT_UINT16:
            put(getattr(r, name), [int(getattr(fb, name)) & 0xFFFF])
        for i, name in enumerate(r.extra_inputs):
            put(r.extra_inputs_start + 2 * i, encode_value(fb.extra.get(name, 0.0), "float32", r.word_order))
        return image

    def decode_feedback(self, image: dict[int, int]) -> Feedback:
        """Input-register image -> Feedback (extras into Feedback.extra)."""
        r = self.registers
        w = 2 if r.feedback_type in ("float32", "int32") else 1
        try:
            measured = {
                n: decode_value([image[getattr(r, n) + i] for i in range(w)], r.feedback_type, r.word_order, r.scale_of(n))
                for n in INPUT_MEASURED
            }
            words = {n: int(image[getattr(r, n)]) for n in INPUT_UINT16}
            extra = {
                n: decode_value(
                    [image[r.extra_inputs_start + 2 * i], image[r.extra_inputs_start + 2 * i + 1]], "float32", r.word_order
                )
                for i, n in enumerate(r.extra_inputs)
            }
        except KeyError as exc:
            raise RegisterDecodeError(f"input register {exc.args[0]} missing from the device's answer") from None
        return Feedback(**measured, **words, extra=extra)

    # -- image helpers ------------------------------------------------------------------------
    @staticmethod
    def image_to_blocks(image: dict[int, int], runs: list[tuple[int, int]]) -> list[tuple[int, list[int]]]:
        """Image -> [(start, values)] per run (missing addresses as 0)."""
        return [(s, [image.get(a, 0) for a in range(s, s + c)]) for s, c in runs]

    @staticmethod
    def blocks_to_image(blocks: list[tuple[int, list[int]]]) -> dict[int, int]:
        return {s + i: int(v) for s, vals in blocks for i, v in enumerate(vals)}
