"""External check of report figures: each SVG parses as XML and holds real marks."""
import json
import sys
import xml.etree.ElementTree as ET

NS = "{http://www.w3.org/2000/svg}"


def main(*paths: str) -> None:
    out = {}
    for p in paths:
        root = ET.parse(p).getroot()
        assert root.tag == NS + "svg", root.tag
        polylines = root.iter(NS + "polyline")
        points = sum(len(pl.get("points", "").split()) for pl in polylines)
        out[p.rsplit("/", 1)[-1]] = {
            "polylines": len(list(root.iter(NS + "polyline"))),
            "polyline_points": points,
            "circles": len(list(root.iter(NS + "circle"))),
            "texts": len(list(root.iter(NS + "text"))),
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main(*sys.argv[1:])
