"""The colours every picture of a run uses: report.png, the bench figures and the Rerun
recording draw robot i, the zones and the targets alike, so one can be held beside the
other.

32 robot colours, distinct at a glance (matplotlib's tab20 and tab20b, darks first, with
the blues and reds left out: red is a sensing zone, blue a comm zone). A team larger than
32 repeats them.
"""

from __future__ import annotations

SENSING_RGB = (231, 76, 60)
COMM_RGB = (52, 120, 219)
TARGET_RGB = (40, 40, 40)

ROBOT_RGB = (
    (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75), (227, 119, 194),
    (127, 127, 127), (188, 189, 34), (23, 190, 207), (57, 59, 121), (107, 110, 207),
    (99, 121, 57), (181, 207, 107), (140, 109, 49), (231, 186, 82), (132, 60, 57),
    (123, 65, 115), (206, 109, 189), (255, 187, 120), (152, 223, 138), (197, 176, 213),
    (196, 156, 148), (247, 182, 210), (219, 219, 141), (158, 218, 229), (82, 84, 163),
    (156, 158, 222), (140, 162, 82), (206, 219, 156), (189, 158, 57), (231, 203, 148),
    (165, 81, 148), (222, 158, 214),
)


def robot_rgb(i: int) -> tuple[int, int, int]:
    return ROBOT_RGB[int(i) % len(ROBOT_RGB)]


def hex_of(rgb) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb[:3])
