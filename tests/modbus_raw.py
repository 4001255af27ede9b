"""A Modbus TCP client written from the specification (MBAP header + PDU), independent of
pymodbus, for the tests that check what the emulated PLC stores and refuses."""

from __future__ import annotations

import socket
import struct


class RawModbus:
    """A Modbus TCP client written from the specification (MBAP header + PDU), independent of
    pymodbus: returns (function code, payload) or ("exception", code)."""

    def __init__(self, address, unit=1, timeout_s=2.0):
        self.sock = socket.create_connection(address, timeout=timeout_s)
        self.unit, self.tid = unit, 0

    def close(self):
        self.sock.close()

    def request(self, pdu: bytes):
        self.tid = (self.tid + 1) & 0xFFFF
        self.sock.sendall(struct.pack(">HHHB", self.tid, 0, len(pdu) + 1, self.unit) + pdu)
        head = self._recv(7)
        tid, proto, length, _unit = struct.unpack(">HHHB", head)
        assert (tid, proto) == (self.tid, 0)
        body = self._recv(length - 1)
        if body[0] & 0x80:
            return "exception", body[1]
        return body[0], body[1:]

    def _recv(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            part = self.sock.recv(n - len(data))
            if not part:
                raise ConnectionError("closed by the server")
            data += part
        return data

    # one method per function code
    def write_single(self, address, value):  # FC6
        return self.request(struct.pack(">BHH", 6, address, value))

    def write_multiple(self, address, values):  # FC16
        return self.request(struct.pack(f">BHHB{len(values)}H", 16, address, len(values), 2 * len(values), *values))

    def mask_write(self, address, and_mask, or_mask):  # FC22: (old AND and) OR (or AND NOT and)
        return self.request(struct.pack(">BHHH", 22, address, and_mask, or_mask))

    def read_write(self, read_address, read_count, write_address, values):  # FC23
        return self.request(struct.pack(f">BHHHHB{len(values)}H", 23, read_address, read_count, write_address,
                                        len(values), 2 * len(values), *values))

    def read_holding(self, address, count):  # FC3
        fc, payload = self.request(struct.pack(">BHH", 3, address, count))
        assert fc == 3
        return list(struct.unpack(f">{count}H", payload[1:]))


def raw_write(client: RawModbus, fc: int, address: int, value: int):
    if fc == 6:
        return client.write_single(address, value)
    if fc == 16:
        return client.write_multiple(address, [value])
    if fc == 22:
        return client.mask_write(address, 0x0000, value)  # AND 0 clears, OR sets: the result is `value`
    if fc == 23:
        return client.read_write(0, 4, address, [value])
    raise AssertionError(fc)
