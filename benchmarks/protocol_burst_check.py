"""Exhaustive check: every burst error of up to 16 bits near the checksum is rejected.

Run: ``python benchmarks/protocol_burst_check.py`` (about a minute). A burst
flips its first and last bit and any bits between. Every burst that starts in
the last two payload bytes of a sample scan frame, or later (the ``*``, the
hex CRC digits, the line end), is tried; the hex-written CRC sits beside the
text there, where the textbook CRC burst guarantee does not apply by itself.
Prints how many bursts were tried and how many were (wrongly) accepted.
"""

from irmap_gui.device import protocol as P


def main() -> None:
    frame = P.encode_scan(41, 6560, [1234, 0, 2999, 7])
    star = frame.index(b"*")
    nbits = len(frame) * 8
    as_int = int.from_bytes(frame, "big")
    tried = accepted = 0
    for start in range((star - 2) * 8, nbits):
        for length in range(1, 17):
            if start + length > nbits:
                break
            for middle in range(2 ** max(length - 2, 0)):
                pattern = (1 | (middle << 1) | (1 << (length - 1))) if length > 1 else 1
                bad = (as_int ^ (pattern << (nbits - start - length))).to_bytes(len(frame), "big")
                tried += 1
                try:
                    P.parse_frame(bad)
                except P.ProtocolError:
                    continue
                accepted += 1
                print("ACCEPTED", start, length, bad)
    print(f"bursts of up to 16 bits tried: {tried}, accepted: {accepted}")


if __name__ == "__main__":
    main()
