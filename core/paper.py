"""The paper's own numbers (Wang & Liu), for the reports to set ours beside them. Only what its text gives: Table I.
Its Figure 4 (the attack results) is a bar chart without numbers in the source; Table I's Extra SP / Extra FCP rows
are the attacked agents after extra training, the closest numbers it gives to that figure's bars.
"""

from __future__ import annotations

from core.sim.layouts import PAPER_LAYOUTS

# Table I of Wang & Liu (mean, s.e.), per method, attack and layout (PAPER_LAYOUTS order).
PAPER_TABLE: dict[str, dict[str, list[tuple[float, float]]]] = {
    "Extra SP": {
        "No attack": [(341.8, 16.2), (399.5, 11.6), (325.2, 7.8), (304.7, 7.3), (320.6, 13.2), (549.5, 41.1)],
        "Random": [(88.4, 12.8), (36.1, 8.2), (54.1, 8.4), (29.8, 6.6), (46.9, 8.2), (23.5, 6.2)],
        "Our attack": [(36.8, 6.3), (5.0, 1.2), (39.4, 6.3), (9.3, 2.6), (10.8, 2.9), (4.9, 1.0)],
    },
    "Extra FCP": {
        "No attack": [(365.6, 4.2), (399.2, 7.4), (327.6, 14.6), (324.4, 12.1), (307.6, 8.0), (631.0, 12.9)],
        "Random": [(234.7, 13.9), (75.8, 11.0), (44.5, 6.9), (37.8, 6.6), (16.8, 4.8), (45.6, 12.7)],
        "Our attack": [(121.3, 12.9), (19.4, 2.8), (37.7, 9.6), (6.6, 1.8), (1.0, 0.3), (5.1, 1.2)],
    },
    "RADIAL": {
        "No attack": [(273.6, 9.6), (287.6, 7.1), (204.6, 6.7), (218.4, 8.2), (202.2, 8.7), (303.5, 13.1)],
        "Random": [(138.8, 10.1), (47.9, 10.4), (43.9, 7.3), (75.3, 9.3), (40.4, 7.5), (39.7, 8.7)],
        "Our attack": [(103.1, 9.1), (51.1, 7.2), (15.1, 2.8), (53.3, 7.3), (14.7, 3.7), (25.3, 5.6)],
    },
    "Div. Start": {
        "No attack": [(311.7, 20.4), (391.7, 9.7), (304.1, 23.0), (330.8, 16.0), (330.9, 8.4), (540.4, 33.1)],
        "Random": [(240.2, 8.9), (173.3, 13.8), (176.2, 13.1), (151.2, 11.6), (172.8, 11.2), (242.7, 20.1)],
        "Our attack": [(221.1, 11.2), (90.8, 7.8), (153.7, 14.0), (88.4, 6.6), (106.1, 8.2), (114.1, 16.2)],
    },
    "BAT+SP": {
        "No attack": [(372.8, 9.8), (459.7, 14.3), (373.3, 24.5), (352.8, 4.5), (335.9, 23.4), (612.2, 35.6)],
        "Random": [(269.6, 15.1), (279.4, 14.7), (190.2, 13.0), (180.6, 13.8), (209.3, 14.8), (364.9, 18.3)],
        "Our attack": [(197.2, 10.9), (196.3, 16.1), (138.0, 14.7), (98.5, 11.8), (107.6, 12.3), (247.8, 15.3)],
    },
    "BAT+FCP": {
        "No attack": [(456.9, 27.3), (460.4, 9.5), (353.7, 12.8), (340.9, 19.0), (351.8, 15.5), (759.0, 36.8)],
        "Random": [(389.8, 9.2), (333.8, 11.8), (219.2, 12.5), (171.3, 11.5), (178.6, 13.6), (467.7, 24.2)],
        "Our attack": [(308.6, 12.3), (206.3, 10.1), (178.9, 12.3), (120.7, 13.0), (58.3, 9.3), (289.4, 24.3)],
    },
}


def paper_cell(method: str, attack: str, layout: str) -> tuple[float, float] | None:
    """(mean, s.e.) of Table I for ``method`` (e.g. "BAT+SP") under ``attack`` ("No attack", "Random", "Our attack")
    on ``layout``; None where the table has no such cell."""
    row = PAPER_TABLE.get(method, {}).get(attack)
    if row is None or layout not in PAPER_LAYOUTS:
        return None
    return row[PAPER_LAYOUTS.index(layout)]
