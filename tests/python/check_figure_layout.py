"""Checks a report figure as a reader sees it: rendered to PNG at its own width by librsvg
(`rsvg-convert`, Debian's librsvg2-bin), nothing is cut at the figure's edges (the title
included), and no legend entry (its swatch) lies over the plot where the curves are.

Usage: check_figure_layout.py FIG.svg OUT.png. Prints what it measured as JSON.
"""
import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import matplotlib.image

NS = "{http://www.w3.org/2000/svg}"

svg, png = sys.argv[1:3]
root = ET.parse(svg).getroot()
width, height = float(root.get("width")), float(root.get("height"))
subprocess.run(["rsvg-convert", "--width", str(int(width)), svg, "-o", png], check=True)
pixels = matplotlib.image.imread(png)
assert pixels.shape[1] == int(width), pixels.shape

# The plot areas: the frames drawn around the data (no fill, grey stroke).
frames = [
    (float(r.get("x")), float(r.get("y")), float(r.get("x")) + float(r.get("width")), float(r.get("y")) + float(r.get("height")))
    for r in root.iter(NS + "rect")
    if r.get("fill") == "none" and r.get("stroke")
]
assert frames, "no plot frame"
# A legend entry is a 10 × 10 colour swatch with its label.
legend = [r for r in root.iter(NS + "rect") if r.get("width") == "10" and r.get("height") == "10"]
over = []
for e in legend:
    x, y = float(e.get("x")), float(e.get("y"))
    for x0, y0, x1, y1 in frames:
        if x0 <= x <= x1 and y0 <= y <= y1:
            over.append((e.tag.replace(NS, ""), x, y))


def ink(block):
    # Anything not (nearly) white: text, lines, marks.
    return int((block[..., :3].min(axis=-1) < 0.9).sum())


edges = {
    "right": ink(pixels[:, -3:]),
    "left": ink(pixels[:, :3]),
    "bottom": ink(pixels[-3:, :]),
}
titles = [t for t in root.iter(NS + "text") if t.get("font-weight") == "bold"]
title_top = min(float(t.get("y")) for t in titles) - 14
title_bottom = max(float(t.get("y")) for t in titles) + 4
title_band = pixels[int(max(title_top, 0)) : int(title_bottom)]
print(
    json.dumps(
        {
            "width": width,
            "height": height,
            "legend_entries": len(legend),
            "legend_over_plot": over,
            "ink_at_edges": edges,
            "title_lines": len(titles),
            "title_ink": ink(title_band),
        }
    )
)
