"""The software E/BOX's ESC, frame by frame, without a socket: the working-counter
rules, addressing, the mailbox rules SOEM relies on and the AL error's ack."""

import struct

import pytest

import tmd
from tmd.ebox import protocol as p
from tmd.ebox.softbox import ETHERTYPE, MBX_IN, MBX_LEN, MBX_OUT, REG_SM, SoftBox
from tmd.virtual import VirtualRig

PARAMS = tmd.load_params()


@pytest.fixture(scope="module")
def rig():
    return VirtualRig(PARAMS, "tmd", seed=0)


@pytest.fixture
def box(rig):
    return SoftBox(rig, PARAMS)


def frame(*datagrams):
    """An EtherCAT frame of (cmd, adp, ado, data) datagrams."""
    body = b""
    for i, (cmd, adp, ado, data) in enumerate(datagrams):
        more = 0x8000 if i < len(datagrams) - 1 else 0
        body += struct.pack("<BBHHHH", cmd, i, adp, ado, len(data) | more, 0) + data + b"\0\0"
    head = b"\xff" * 6 + b"\x01" * 6 + struct.pack("!H", ETHERTYPE)
    return head + struct.pack("<H", len(body) | 0x1000) + body


def answers(box, *datagrams):
    """[(adp, data, wkc)] of each datagram of the answered frame."""
    out = box.process(frame(*datagrams))
    pos, got = 16, []
    for _, _, _, data in datagrams:
        adp = struct.unpack_from("<H", out, pos + 2)[0]
        n = len(data)
        got.append((adp, out[pos + 10:pos + 10 + n], struct.unpack_from("<H", out,
                                                                        pos + 10 + n)[0]))
        pos += 12 + n
    return got


APRD, APWR, FPRD, FPWR, FPRW, BRD, BWR = 1, 2, 4, 5, 6, 7, 8


def test_auto_increment_and_configured_addresses(box):
    (adp, data, wkc), = answers(box, (APRD, 0, 0x0000, bytes(2)))
    assert wkc == 1 and adp == 1 and data[0] == 0x11  # addressed at position 0
    (_, _, wkc), = answers(box, (APRD, 0xFFFF, 0x0000, bytes(2)))
    assert wkc == 0  # the second slave's datagram: not this one
    (_, _, wkc), = answers(box, (APWR, 0, 0x0010, struct.pack("<H", 0x1001)))
    assert wkc == 1
    (_, data, wkc), = answers(box, (FPRD, 0x1001, 0x0010, bytes(2)))
    assert wkc == 1 and data == struct.pack("<H", 0x1001)
    (_, _, wkc), = answers(box, (FPRW, 0x1001, 0x0012, bytes(2)))
    assert wkc == 3  # read and write
    (_, _, wkc), = answers(box, (FPRD, 0x1002, 0x0010, bytes(2)))
    assert wkc == 0


def test_a_broadcast_read_ors_into_the_datagram(box):
    (adp, data, wkc), = answers(box, (BRD, 0, 0x0130, b"\x00\x80"))
    assert wkc == 1 and adp == 1 and data == bytes([p.INIT, 0x80])


def _sdo_upload(box, index, sub):
    req = struct.pack("<HHBB", 10, 0, 0, 0x13) + struct.pack("<HBHBI", 2 << 12, 0x40, index,
                                                             sub, 0)
    (_, _, wkc), = answers(box, (FPWR, 0x1001, MBX_OUT, req.ljust(MBX_LEN, b"\0")))
    assert wkc == 1
    (_, status, _), = answers(box, (FPRD, 0x1001, REG_SM + 8 + 5, bytes(1)))
    assert status[0] & 0x08  # SM1 full
    (_, mbx, wkc), = answers(box, (FPRD, 0x1001, MBX_IN, bytes(MBX_LEN)))
    assert wkc == 1
    (_, status, _), = answers(box, (FPRD, 0x1001, REG_SM + 8 + 5, bytes(1)))
    assert not status[0] & 0x08  # its last byte read: empty again
    return mbx


def test_the_mailbox_and_the_sdo_server(box):
    answers(box, (APWR, 0, 0x0010, struct.pack("<H", 0x1001)))
    (_, _, wkc), = answers(box, (FPRD, 0x1001, MBX_IN, bytes(MBX_LEN)))
    assert wkc == 0  # an empty mailbox read does not count
    mbx = _sdo_upload(box, 0x1009, 0)
    service, cmd, index = struct.unpack_from("<HBH", mbx, 6)
    assert service >> 12 == 3 and cmd == 0x43 | (1 << 2) and index == 0x1009
    assert mbx[12:15] == b"1.0"
    mbx = _sdo_upload(box, 0x5555, 0)
    service, cmd, index, sub, code = struct.unpack_from("<HBHBI", mbx, 6)
    assert service >> 12 == 2 and cmd == 0x80 and code == 0x06020000  # an abort SOEM sees


def test_sm_status_bytes_are_read_only(box):
    answers(box, (APWR, 0, 0x0010, struct.pack("<H", 0x1001)))
    answers(box, (FPWR, 0x1001, REG_SM + 8, struct.pack("<HHBBBB", MBX_IN, MBX_LEN, 0x22, 0xFF,
                                                        1, 0)))
    (_, status, _), = answers(box, (FPRD, 0x1001, REG_SM + 8 + 5, bytes(1)))
    assert status[0] == 0  # SOEM writes whole SM records; the status is the ESC's


def test_an_error_stays_until_acknowledged(box):
    answers(box, (APWR, 0, 0x0010, struct.pack("<H", 0x1001)))
    answers(box, (FPWR, 0x1001, 0x0120, struct.pack("<H", p.PREOP)))
    answers(box, (FPWR, 0x1001, 0x0120, struct.pack("<H", p.OP)))  # from PRE-OP: refused
    (_, st, _), = answers(box, (FPRD, 0x1001, 0x0130, bytes(6)))
    assert st[0] == p.PREOP | p.STATE_ERROR and struct.unpack_from("<H", st, 4)[0] == 0x0011
    answers(box, (FPWR, 0x1001, 0x0120, struct.pack("<H", p.INIT)))  # no ack: stays
    (_, st, _), = answers(box, (FPRD, 0x1001, 0x0130, bytes(2)))
    assert st[0] == p.PREOP | p.STATE_ERROR
    answers(box, (FPWR, 0x1001, 0x0120, struct.pack("<H", p.INIT | p.STATE_ACK)))
    (_, st, _), = answers(box, (FPRD, 0x1001, 0x0130, bytes(2)))
    assert st[0] == p.INIT


def test_the_assignment_keeps_coes_rule():
    """An entry of 0x1C12/0x1C13 is written only while :00 is 0 (abort 0x06010003),
    :00 at most 1, the PDO one of the box's; SOEM's config_map then maps what :00 says."""
    from tmd.ebox.slave import Assignment, AssignmentAbort

    a = Assignment(0x1601, 0x1A01)
    with pytest.raises(AssignmentAbort) as e:
        a.write(0x1C12, 1, struct.pack("<H", 0x1600))  # :01 alone, as SOEM's ebox.c writes it
    assert e.value.code == 0x06010003 and a.pdo(0x1C12) == 0x1601
    a.write(0x1C12, 0, b"\x00")
    assert a.pdo(0x1C12) is None  # nothing assigned: nothing mapped
    with pytest.raises(AssignmentAbort) as e:
        a.write(0x1C12, 1, struct.pack("<H", 0x1A00))  # an input PDO in the output assignment
    assert e.value.code == 0x06090030
    a.write(0x1C12, 1, struct.pack("<H", 0x1600))
    with pytest.raises(AssignmentAbort) as e:
        a.write(0x1C12, 0, b"\x02")
    assert e.value.code == 0x06090031
    a.write(0x1C12, 0, b"\x01")
    assert a.pdo(0x1C12) == 0x1600 and a.pdo(0x1C13) == 0x1A01
