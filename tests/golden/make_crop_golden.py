#!/usr/bin/env python3
"""Writes tests/golden/crops_pil.json: windows of a fixed synthetic RGB image resized with
PIL's Image.resize(..., Image.BICUBIC) (what CLIP's processor uses), as uint8 values, to
check the crop kernel's resampling against PIL. Needs Pillow; run once, output committed."""
import json
from PIL import Image

W, H = 90, 70


def pixel(x, y, c):
    return (x * 37 + y * 91 + c * 53 + (x * y) % 29) % 256


def main():
    img = Image.new("RGB", (W, H))
    img.putdata([tuple(pixel(x, y, c) for c in range(3)) for y in range(H) for x in range(W)])
    cases = []
    for (x0, y0, win, size) in [(0, 0, 64, 32), (26, 6, 64, 32), (10, 20, 32, 32), (5, 7, 20, 32), (40, 30, 30, 12)]:
        crop = img.crop((x0, y0, x0 + win, y0 + win)).resize((size, size), Image.BICUBIC)
        px = list(crop.getdata())
        cases.append({"x0": x0, "y0": y0, "win": win, "size": size,
                      "rgb": [[p[c] for p in px] for c in range(3)]})
    with open("tests/golden/crops_pil.json", "w") as f:
        json.dump({"width": W, "height": H, "formula": "(x*37 + y*91 + c*53 + (x*y)%29) % 256", "cases": cases}, f)


if __name__ == "__main__":
    main()
