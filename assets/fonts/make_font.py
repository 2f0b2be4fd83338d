#!/usr/bin/env python3
"""Build assets/fonts/DejaVuSans-subset.ttf from DejaVu Sans (fonttools >= 4).

    python3 make_font.py /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf DejaVuSans-subset.ttf

Three changes to the upstream font, all for plotters' `ab_glyph` text
backend (plotters 0.3.7), which places each glyph's *ink box* at the pen
position instead of the glyph origin (it drops the left side bearing) and
does no shaping:

1. Subset to the characters the figures need (see UNICODES); drop hinting
   and the OpenType layout tables (ab_glyph reads only the legacy `kern`).
2. Add an empty one-point contour at the origin (0, 0) to every glyph with
   ink, so every ink box starts at x <= 0 and ab_glyph's placement equals
   the designed one. The point has no area and draws nothing; other
   renderers are unaffected.
3. Precompose θ̇ and φ̇ (a combining dot above needs mark positioning, which
   ab_glyph lacks) as private-use glyphs U+E000 and U+E001;
   src/plots/style.rs maps "θ\u0307" / "φ\u0307" to them. (ṡ is
   precomposed in Unicode, U+1E61.)

The result keeps the family name "DejaVu Sans": it contains neither
"Bitstream", "Vera" nor "Arev", as the licences require of modified fonts
(LICENSE-DejaVu.txt).
"""

import sys

from fontTools import subset
from fontTools.ttLib import TTFont
from fontTools.ttLib.tables import ttProgram
from fontTools.ttLib.tables._g_l_y_f import Glyph, GlyphComponent, GlyphCoordinates

UNICODES = (
    "U+0020-007E,U+00A0-017F,U+0300-036F,U+0370-03FF,U+1E00-1EFF,"
    "U+2000-206F,U+2070-209F,U+2190-21FF,U+2200-22FF"
)
ANCHOR = "originAnchor"
# (code point, base glyph, vertical offset of the dot in font units). The
# dot's ink starts at y = 1323, 176 above the x-height bases it is drawn
# for (s, x: top 1147); θ is taller (top 1572), φ is not (top 1128).
DOTTED = [(0xE000, "theta", 1572 + 150 - 1323), (0xE001, "phi", 0)]


def main(src: str, dst: str) -> None:
    font = TTFont(src)
    opts = subset.Options()
    opts.layout_features = []
    opts.drop_tables += ["MATH", "GSUB", "GPOS", "GDEF", "FFTM"]
    opts.legacy_kern = True
    opts.hinting = False
    opts.glyph_names = True
    sub = subset.Subsetter(opts)
    sub.populate(unicodes=subset.parse_unicodes(UNICODES))
    sub.subset(font)

    glyf, hmtx = font["glyf"], font["hmtx"]
    order = list(font.getGlyphOrder())

    anchor = Glyph()
    anchor.numberOfContours = 1
    anchor.coordinates = GlyphCoordinates([(0, 0)])
    anchor.flags = bytearray([1])
    anchor.endPtsOfContours = [0]
    anchor.program = ttProgram.Program()
    anchor.program.fromBytecode(b"")
    glyf[ANCHOR] = anchor
    hmtx[ANCHOR] = (0, 0)

    def component(name: str, x: int, y: int) -> GlyphComponent:
        c = GlyphComponent()
        c.glyphName, c.x, c.y, c.flags = name, x, y, 0x4  # ROUND_XY_TO_GRID
        return c

    # x-centre of the dot's ink (its last contour is a one-point mark anchor)
    dot_centre = (-606 + -422) / 2
    cmaps = [t for t in font["cmap"].tables if t.isUnicode()]
    for code, base, dy in DOTTED:
        g = glyf[base]
        g.recalcBounds(glyf)
        dx = round((g.xMin + g.xMax) / 2 - dot_centre)
        name = f"uni{code:04X}"
        comp = Glyph()
        comp.numberOfContours = -1
        comp.components = [component(base, 0, 0), component("uni0307", dx, dy)]
        glyf[name] = comp
        hmtx[name] = hmtx[base]
        for t in cmaps:
            t.cmap[code] = name

    for name in list(glyf.keys()):
        if name == ANCHOR:
            continue
        g = glyf[name]
        if g.isComposite():
            g.components.append(component(ANCHOR, 0, 0))
        elif g.numberOfContours > 0:
            coords = list(g.coordinates) + [(0, 0)]
            g.coordinates = GlyphCoordinates(coords)
            g.flags = bytearray(g.flags) + bytearray([1])
            g.endPtsOfContours = list(g.endPtsOfContours) + [len(coords) - 1]
            g.numberOfContours += 1
        else:
            continue
        g.recalcBounds(glyf)
        hmtx[name] = (hmtx[name][0], g.xMin)

    new = [ANCHOR] + [f"uni{code:04X}" for code, _, _ in DOTTED]
    full = list(dict.fromkeys(order + new))
    font.setGlyphOrder(full)
    glyf.glyphOrder = full
    font.save(dst)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
