"""Dynamixel packet framing for the device side (the emulator) and for tests.

The driver side uses dynamixel_sdk; this module is the independent implementation the
emulator answers with, so a test that passes shows two implementations agree.

Protocol 1.0: ``FF FF ID LEN INST/ERR P... CHK``, LEN = params + 2,
CHK = ~(ID + LEN + INST + sum(P)) & 0xFF.
Protocol 2.0: ``FF FF FD 00 ID LEN_L LEN_H INST [ERR] P... CRC_L CRC_H``, LEN = bytes after
LEN up to and including the CRC, byte-stuffed (``FF FF FD`` -> ``FF FF FD FD`` from INST on),
CRC-16 (poly 0x8005, init 0, not reflected) over everything before the CRC, after stuffing.
"""

from __future__ import annotations

from dataclasses import dataclass

BROADCAST_ID = 0xFE

PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
REBOOT, CLEAR, STATUS = 0x08, 0x10, 0x55
SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE = 0x82, 0x83, 0x92, 0x93

P1_HEADER = b'\xff\xff'
P2_HEADER = b'\xff\xff\xfd\x00'
P1_MAX_LEN = 250


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    """CRC-16/BUYPASS as Protocol 2.0 uses it."""
    crc = 0
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def checksum1(body: bytes | bytearray) -> int:
    """Protocol 1.0 checksum of ID, LEN, INST/ERR and the parameters."""
    return ~sum(body) & 0xFF


def stuff(payload: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD (P2 byte stuffing of INST + params)."""
    out = bytearray()
    for b in payload:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    """Remove the 0xFD that stuffing inserted."""
    out = bytearray()
    i = 0
    while i < len(payload):
        b = payload[i]
        out.append(b)
        if (b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF
                and i + 1 < len(payload) and payload[i + 1] == 0xFD):
            i += 1  # skip the stuffed byte
        i += 1
    return bytes(out)


def encode1(dxl_id: int, inst_or_error: int, params: bytes = b'') -> bytes:
    """A Protocol 1.0 packet (instruction or status)."""
    body = bytes([dxl_id, len(params) + 2, inst_or_error]) + bytes(params)
    return P1_HEADER + body + bytes([checksum1(body)])


def encode2(dxl_id: int, instruction: int, params: bytes = b'') -> bytes:
    """A Protocol 2.0 packet; for a status packet pass STATUS and ``error + params``."""
    payload = stuff(bytes([instruction]) + bytes(params))
    length = len(payload) + 2
    head = P2_HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    crc = crc16(head + payload)
    return head + payload + bytes([crc & 0xFF, crc >> 8])


def status2(dxl_id: int, error: int, params: bytes = b'') -> bytes:
    return encode2(dxl_id, STATUS, bytes([error]) + bytes(params))


@dataclass
class Packet:
    """A decoded instruction packet. ``valid`` is False when the checksum/CRC failed."""

    dxl_id: int
    instruction: int
    params: bytes
    valid: bool = True
    raw: bytes = b''


class Decoder:
    """Incremental decoder: feed bytes, get whole packets; resynchronises on garbage."""

    def __init__(self, protocol: str) -> None:
        self.protocol = protocol
        self.buffer = bytearray()
        self.discarded = 0

    def feed(self, data: bytes) -> list[Packet]:
        self.buffer += data
        packets = []
        while True:
            packet = self._next()
            if packet is None:
                return packets
            packets.append(packet)

    def reset(self) -> None:
        self.discarded += len(self.buffer)
        self.buffer.clear()

    def _drop(self, n: int) -> None:
        del self.buffer[:n]
        self.discarded += n

    def _next(self) -> Packet | None:
        header = P1_HEADER if self.protocol == '1.0' else P2_HEADER
        while True:
            start = self.buffer.find(header)
            if start < 0:
                keep = len(header) - 1   # a header may be split across reads
                if len(self.buffer) > keep:
                    self._drop(len(self.buffer) - keep)
                return None
            if start:
                self._drop(start)
            packet = self._p1() if self.protocol == '1.0' else self._p2()
            if packet is not False:
                return packet
            self._drop(1)  # implausible header: skip a byte and search again

    def _p1(self) -> Packet | None | bool:
        buf = self.buffer
        if len(buf) < 4:
            return None
        if buf[2] == 0xFF:           # FF FF FF ...: the real header starts one byte later
            return False
        length = buf[3]
        if length < 2 or length > P1_MAX_LEN:
            return False
        total = length + 4
        if len(buf) < total:
            return None
        raw = bytes(buf[:total])
        del buf[:total]
        valid = checksum1(raw[2:-1]) == raw[-1]
        return Packet(raw[2], raw[4], raw[5:-1], valid, raw)

    def _p2(self) -> Packet | None | bool:
        buf = self.buffer
        if len(buf) < 7:
            return None
        length = buf[5] | (buf[6] << 8)
        if length < 3 or length > 1024:
            return False
        total = length + 7
        if len(buf) < total:
            return None
        raw = bytes(buf[:total])
        del buf[:total]
        valid = crc16(raw[:-2]) == (raw[-2] | (raw[-1] << 8))
        payload = unstuff(raw[7:-2])
        return Packet(raw[4], payload[0], payload[1:], valid, raw)
