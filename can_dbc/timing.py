"""How long a frame holds the bus: the wire's own timing, the same for every device and every reader.

The bus load in the metrics, the fault injector's bus occupancy (delay, babble,
bus-off) and the frame timing of the benchmark all count bits with `frame_bits`.
"""

from __future__ import annotations

INTERFRAME_BITS = 3  # intermission between frames: part of the bus time every frame costs
# An error frame: error flag superposition up to 12 bits, delimiter 8, then the intermission.
ERROR_FRAME_BITS = 12 + 8 + INTERFRAME_BITS


def frame_bits(dlc: int, is_remote: bool = False, is_error: bool = False, is_extended_id: bool = False) -> int:
    """Worst-case bus time of one classic CAN frame, in bits, intermission included.

    Standard (11-bit ID) data frame with n data bytes: 44 + 8n bits (SOF 1, ID 11,
    RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15, CRC delimiter 1, ACK 2, EOF 7).
    Bit stuffing applies from SOF to the end of the CRC, 34 + 8n bits; after the
    first stuff bit (5 equal bits) every 4 more bits can force one, so at worst
    floor((34 + 8n - 1) / 4) stuff bits. Plus 3 bits of intermission:
    n = 8 gives 44 + 64 + 3 = 111 bits unstuffed and 111 + 24 = 135 at worst.
    Extended (29-bit ID) frames: 64 + 8n bits, 54 + 8n of them stuffable.
    A remote frame carries no data whatever its DLC (n = 0); DLC 9-15 means 8 bytes.
    """
    if is_error:
        return ERROR_FRAME_BITS
    n = 0 if is_remote else min(dlc, 8)
    fixed, stuffable = (64, 54) if is_extended_id else (44, 34)
    return fixed + 8 * n + (stuffable + 8 * n - 1) // 4 + INTERFRAME_BITS
