"""docs/protocol.md's packet table is the code's layout: every field's offset, size and type,
the kinds' numbers and the flags' bits, read from the page and from ``rig_protocol``."""
from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest

from ehs_rig import rig_protocol as rp

pytestmark = pytest.mark.pure

DOC = Path(__file__).resolve().parents[1] / 'docs' / 'protocol.md'
NAMES = ('magic', 'version', 'kind', 'flags', 'sequence', 'timestamp_ns', 'ref', 'a', 'b', 'c',
         'd', 'ack', 'reserved')
TYPES = {'s': 'bytes', 'x': 'bytes', 'B': 'u8', 'H': 'u16', 'Q': 'u64', 'd': 'f64'}


def _doc_rows() -> list[tuple[int, int, str, str, str]]:
    rows = re.findall(r'^\| (\d+) \| (\d+) \| (\w+) \| (\w+) \| (.*) \|$', DOC.read_text(), re.M)
    return [(int(o), int(n), name, kind, meaning) for o, n, name, kind, meaning in rows]


def _code_rows() -> list[tuple[int, int, str, str]]:
    """(offset, size, name, type) from the body's struct format, then the MAC."""
    fmt = rp._BODY.format
    assert fmt[0] == '<'  # little-endian, no padding
    out, offset = [], 0
    for (count, code), name in zip(re.findall(r'(\d*)([a-zA-Z])', fmt[1:]), NAMES, strict=True):
        size = struct.calcsize('<' + count + code)
        out.append((offset, size, name, TYPES[code]))
        offset += size
    assert offset == rp.BODY_SIZE
    return [*out, (offset, rp.MAC_SIZE, 'mac', 'bytes')]


def test_the_packet_table_is_the_codes_layout() -> None:
    doc = _doc_rows()
    assert [r[:4] for r in doc] == _code_rows()
    assert doc[-1][0] + doc[-1][1] == rp.PACKET_SIZE == 120


def test_the_kinds_and_flags_are_the_codes_numbers() -> None:
    meaning = {name: text for _o, _n, name, _t, text in _doc_rows()}
    for kind in ('MEASUREMENT', 'COMMAND', 'HEARTBEAT', 'RESET'):
        assert f'{getattr(rp, kind)} {kind}' in meaning['kind'], kind
    for flag in ('SAFE_HOLD', 'DEVICE_WATCHDOG', 'RESET_DONE'):
        bit = getattr(rp, flag).bit_length() - 1
        assert getattr(rp, flag) == 1 << bit and f'bit {bit} {flag}' in meaning['flags'], flag
    assert rp.MAGIC.decode() in meaning['magic'] and str(rp.VERSION) == meaning['version']
