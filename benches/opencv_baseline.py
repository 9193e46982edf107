"""A straightforward OpenCV pipeline on the same frames as `accom extract`, for comparison.

Pupil: Otsu threshold of the blurred frame, closing (fills the ring and glints), the
largest roughly round dark contour, cv2.fitEllipse. Ring: inside the pupil, a threshold
half-way between the pupil's median and its brightest pixels, the largest contour,
cv2.fitEllipse. Calibrated like accom: ring diameter linear in refraction, fitted on the
trial-lens clip; pupil px/mm through the origin.

    accom sim-frames --out /tmp/cal --trial-lenses --seed S
    accom sim-frames --out /tmp/clip --frames 900 --seed S
    python3 benches/opencv_baseline.py /tmp/cal /tmp/clip

Needs numpy and opencv-python-headless (pip install opencv-python-headless). Not used by the
product or its tests.
"""
import csv
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def measure(img):
    blur = cv2.GaussianBlur(img, (5, 5), 0)
    _, dark = cv2.threshold(blur, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    dark = cv2.morphologyEx(dark, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (25, 25)))
    contours, _ = cv2.findContours(dark, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    best = None
    for c in contours:
        area = cv2.contourArea(c)
        if area < 2000 or len(c) < 20:
            continue
        perimeter = cv2.arcLength(c, True)
        circularity = 4 * np.pi * area / max(perimeter * perimeter, 1e-9)
        if circularity > 0.75 and (best is None or area > best[0]):
            best = (area, c)
    if best is None:
        return None, None
    (px, py), (pa, pb), _ = cv2.fitEllipse(best[1])
    pupil_d = (pa + pb) / 2
    mask = np.zeros_like(img)
    cv2.ellipse(mask, ((px, py), (pa * 0.9, pb * 0.9), 0), 255, -1)
    inside = img[mask > 0]
    if inside.size < 100:
        return pupil_d, None
    level = np.median(inside) + 0.5 * (np.percentile(inside, 99.5) - np.median(inside))
    bright = ((img > level) & (mask > 0)).astype(np.uint8) * 255
    contours, _ = cv2.findContours(bright, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contours = [c for c in contours if len(c) >= 20]
    if not contours:
        return pupil_d, None
    ring = max(contours, key=cv2.contourArea)
    (_, _), (ra, rb), _ = cv2.fitEllipse(ring)
    return pupil_d, (ra + rb) / 2


def run(clip):
    files = sorted(p for p in Path(clip).glob("*.png"))
    truth = list(csv.DictReader(open(Path(clip) / "truth.csv")))
    images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    started = time.perf_counter()
    results = [measure(i) for i in images]
    seconds = time.perf_counter() - started
    return truth, results, len(images) / seconds


def main():
    cv2.setNumThreads(1)
    cal_truth, cal, _ = run(sys.argv[1])
    x, y, mm, px = [], [], [], []
    for t, (p, r) in zip(cal_truth, cal):
        if p is not None and r is not None:
            x.append(float(t["refraction_d"]))
            y.append(r)
            mm.append(float(t["pupil_mm"]))
            px.append(p)
    slope, intercept = np.polyfit(x, y, 1)
    px_per_mm = float(np.dot(px, mm) / np.dot(mm, mm))
    truth, res, fps = run(sys.argv[2])
    ref_err, pupil_err = [], []
    blink = blink_rej = good = good_rej = 0
    for t, (p, r) in zip(truth, res):
        valid = p is not None and r is not None
        if t["blink"] == "1":
            blink += 1
            blink_rej += not valid
        if t["good"] == "1":
            good += 1
            good_rej += not valid
        if valid:
            ref_err.append((r - intercept) / slope - float(t["refraction_d"]))
            pupil_err.append(p / px_per_mm - float(t["pupil_mm"]))
    rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")
    print(
        f"opencv: refraction RMS {rms(ref_err):.4f} D, pupil RMS {rms(pupil_err):.4f} mm, "
        f"blink frames rejected {100 * blink_rej / max(blink, 1):.1f} % of {blink}, "
        f"good frames rejected {100 * good_rej / max(good, 1):.1f} % of {good}, "
        f"{fps:.0f} frames/s on one core (decoding excluded)"
    )


if __name__ == "__main__":
    main()
