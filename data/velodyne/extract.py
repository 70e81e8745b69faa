#!/usr/bin/env python3
"""Writes the Velodyne packets of a rosbag2 bag (SQLite storage, velodyne_msgs/VelodyneScan
messages in CDR) as a classic pcap file, one UDP datagram per packet, the way a packet
capture of the sensor looks (see NOTICE.md).

    python3 extract.py BAG.db3 OUT.pcap FIRST_MESSAGE LAST_MESSAGE

Messages are numbered from 0 in timestamp order; FIRST..=LAST are written. Each record
is stamped with the packet's own stamp; Ethernet, IPv4 and UDP headers are made up
(127.0.0.1 to 127.0.0.1, port 2368, the sensors' default data port).
"""
import sqlite3
import struct
import sys

PACKET = 1206
PORT = 2368


def packets(db: str, first: int, last: int):
    con = sqlite3.connect(db)
    rows = con.execute("select data from messages order by timestamp").fetchall()
    for (data,) in rows[first : last + 1]:
        b = data[4:]  # CDR encapsulation header
        off = 8  # header.stamp
        (n,) = struct.unpack_from("<I", b, off)
        off = (off + 4 + n + 3) & ~3  # header.frame_id, aligned
        (count,) = struct.unpack_from("<I", b, off)
        off += 4
        for _ in range(count):
            sec, nsec = struct.unpack_from("<iI", b, off)
            yield sec, nsec, b[off + 8 : off + 8 + PACKET]
            off = (off + 8 + PACKET + 3) & ~3


def checksum(header: bytes) -> int:
    s = sum(struct.unpack(f"!{len(header) // 2}H", header))
    s = (s & 0xFFFF) + (s >> 16)
    s = (s & 0xFFFF) + (s >> 16)
    return ~s & 0xFFFF


def frame(payload: bytes) -> bytes:
    udp = struct.pack("!HHHH", PORT, PORT, 8 + len(payload), 0)
    lo = bytes([127, 0, 0, 1])
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp) + len(payload), 0, 0, 64, 17, 0, lo, lo)
    ip = ip[:10] + struct.pack("!H", checksum(ip)) + ip[12:]
    eth = b"\xff" * 6 + b"\x00" * 6 + b"\x08\x00"
    return eth + ip + udp + payload


def main() -> None:
    db, out, first, last = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    with open(out, "wb") as f:
        f.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
        for sec, nsec, payload in packets(db, first, last):
            rec = frame(payload)
            f.write(struct.pack("<IIII", sec, nsec // 1000, len(rec), len(rec)))
            f.write(rec)


if __name__ == "__main__":
    main()
