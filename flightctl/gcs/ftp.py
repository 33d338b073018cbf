"""FILE_TRANSFER_PROTOCOL: not offered, so every request is NAKed at once.

The face does not advertise MAVLink FTP (AUTOPILOT_VERSION has no FTP capability); a request that
comes anyway is answered at once with a NAK (:func:`ftp_nak`), not left to time out. The NAK carries
the request's sequence number + 1 and its session; its error is FILENOTFOUND (10) for OPENFILERO (4),
CREATEFILE (6) and CREATEDIRECTORY (9), and 9 for anything else. (That 9 was written as
"UnknownCommand", which MAV_FTP_ERR numbers 7; 9 is FILEPROTECTED. It is kept as the face has always
sent it.) An ACK or NAK is never answered.
"""

from __future__ import annotations

from protocols.mavlink import mavlink2

m = mavlink2

_OPENS = (m.MAV_FTP_OPCODE_OPENFILERO, m.MAV_FTP_OPCODE_CREATEFILE, m.MAV_FTP_OPCODE_CREATEDIRECTORY)
_OTHER_ERROR = m.MAV_FTP_ERR_FILEPROTECTED  # (meant as MAV_FTP_ERR_UNKNOWNCOMMAND; see the docstring)
_PAYLOAD_LEN = 251


def ftp_nak(request: bytes) -> list[int] | None:
    """The FILE_TRANSFER_PROTOCOL payload that NAKs the request payload ``request``, or None."""
    seq = int.from_bytes(request[0:2], "little") if len(request) >= 2 else 0
    session = request[2] if len(request) > 2 else 0
    opcode = request[3] if len(request) > 3 else 0
    if opcode in (m.MAV_FTP_OPCODE_ACK, m.MAV_FTP_OPCODE_NAK):  # never answer those
        return None
    err = m.MAV_FTP_ERR_FILENOTFOUND if opcode in _OPENS else _OTHER_ERROR
    # header: seq(2) session opcode=NAK size req_opcode burst_complete padding offset(4), then data
    payload = (
        ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        + bytes([session, m.MAV_FTP_OPCODE_NAK, 1, opcode, 0, 0])
        + (0).to_bytes(4, "little")
        + bytes([err])
    )
    return list(payload + bytes(_PAYLOAD_LEN - len(payload)))
