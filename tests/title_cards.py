"""Fixture frames for the large-text-title filter, built from real photographs.

Every frame is 640x360 RGB uint8 (a 16:9 video frame). Backgrounds are scikit-image's bundled
photographs (offline, no download); text is drawn by cv2.putText with FONT_HERSHEY_SIMPLEX /
FONT_HERSHEY_DUPLEX (OpenCV 5.x renders these as filled sans-serif glyphs; OpenCV 4's stroke
fonts would give somewhat different coverages).
Title cards are what WSVD wants to drop (opening titles, chapter cards, credits); non-titles are
ordinary footage that merely contains a little text, which must be kept.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import cv2
import numpy as np
import skimage.data

FRAME_W, FRAME_H = 640, 360
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
SIMPLEX = cv2.FONT_HERSHEY_SIMPLEX
DUPLEX = cv2.FONT_HERSHEY_DUPLEX
# Subtitles are drawn about 0.8 scale at 640 px wide (~18 px cap height), like burnt-in subs.
SUBTITLE_SCALE = 0.8
# Title backgrounds are dimmed photos, as in a fade-to-title or a blurred-plate title card.
DIM_FACTOR = 0.35
BLUR_SIGMA = 9.0

Frame = np.ndarray


def photo(name: str) -> Frame:
    """A scikit-image photo centre-cropped to 16:9 and resized to 640x360.

    `name` is a skimage.data function (astronaut, chelsea, coffee, rocket); "motorcycle_left" and
    "motorcycle_right" are the two views of skimage.data.stereo_motorcycle().
    """
    if name.startswith("motorcycle_"):
        left, right, _disparity = skimage.data.stereo_motorcycle()
        image = left if name == "motorcycle_left" else right
    else:
        image = getattr(skimage.data, name)()
    return _fit_16_9(np.ascontiguousarray(image[..., :3]))


def _fit_16_9(image: Frame) -> Frame:
    """Centre-crop to the frame aspect ratio, then resize (no distortion of the content)."""
    h, w = image.shape[:2]
    crop_h = min(h, round(w * FRAME_H / FRAME_W))
    crop_w = min(w, round(crop_h * FRAME_W / FRAME_H))
    top, left = (h - crop_h) // 2, (w - crop_w) // 2
    cropped = image[top : top + crop_h, left : left + crop_w]
    return cv2.resize(cropped, (FRAME_W, FRAME_H), interpolation=cv2.INTER_AREA)


def dimmed(image: Frame, *, blur: bool) -> Frame:
    """Darken (and optionally Gaussian-blur) a photo so that it reads as a title background."""
    out = cv2.GaussianBlur(image, (0, 0), BLUR_SIGMA) if blur else image
    return (out.astype(np.float32) * DIM_FACTOR).astype(np.uint8)


def draw_lines(
    image: Frame,
    lines: Sequence[str],
    *,
    font: int,
    scale: float,
    centre_y: int,
    color: tuple[int, int, int] = WHITE,
    outline: bool = False,
    dx: int = 0,
) -> Frame:
    """Draw horizontally centred lines of text around `centre_y`; returns a new frame.

    `outline` adds a black border as burnt-in subtitles have; `dx` shifts the text sideways,
    which is how the same title is placed with a small disparity in the two stereo views.
    """
    out = image.copy()
    thickness = max(1, round(2 * scale))
    (_, line_h), _ = cv2.getTextSize("Ag", font, scale, thickness)
    pitch = round(line_h * 1.8)
    top = centre_y - (pitch * (len(lines) - 1)) // 2
    for i, text in enumerate(lines):
        (text_w, _), _ = cv2.getTextSize(text, font, scale, thickness)
        org = ((FRAME_W - text_w) // 2 + dx, top + i * pitch + line_h // 2)
        if outline:
            cv2.putText(out, text, org, font, scale, BLACK, thickness + 3, cv2.LINE_AA)
        cv2.putText(out, text, org, font, scale, color, thickness, cv2.LINE_AA)
    return out


def black() -> Frame:
    return np.zeros((FRAME_H, FRAME_W, 3), np.uint8)


# --- title cards: must be rejected --------------------------------------------------------


def title_black_one_line() -> Frame:
    """One line of big white DUPLEX text (scale 2.5) centred on black: a chapter card."""
    return draw_lines(black(), ["CHAPTER ONE"], font=DUPLEX, scale=2.5, centre_y=FRAME_H // 2)


def title_black_three_lines() -> Frame:
    """Opening credits on black: three lines of SIMPLEX text at scale 1.6."""
    lines = ["A FILM BY", "JANE DOE", "IN 3D"]
    return draw_lines(black(), lines, font=SIMPLEX, scale=1.6, centre_y=FRAME_H // 2)


def title_dimmed_coffee() -> Frame:
    """coffee() darkened to 35 %, two lines of DUPLEX scale 2.0 on top: a title over footage."""
    lines = ["MORNING", "COFFEE"]
    return draw_lines(
        dimmed(photo("coffee"), blur=False), lines, font=DUPLEX, scale=2.0, centre_y=FRAME_H // 2
    )


def title_blurred_rocket() -> Frame:
    """rocket() blurred (sigma 9) and darkened, two lines of SIMPLEX scale 2.2: a title plate."""
    lines = ["LIFTOFF", "PART II"]
    return draw_lines(
        dimmed(photo("rocket"), blur=True), lines, font=SIMPLEX, scale=2.2, centre_y=FRAME_H // 2
    )


def title_plain_colour() -> Frame:
    """A flat plate in chelsea()'s mean colour, dimmed, with two lines of DUPLEX scale 2.2."""
    mean_colour = photo("chelsea").reshape(-1, 3).mean(axis=0) * DIM_FACTOR
    plate = np.broadcast_to(mean_colour.astype(np.uint8), (FRAME_H, FRAME_W, 3)).copy()
    lines = ["THE CAT", "RETURNS"]
    return draw_lines(plate, lines, font=DUPLEX, scale=2.2, centre_y=FRAME_H // 2)


def title_stereo_pair() -> tuple[Frame, Frame]:
    """Both views of stereo_motorcycle(), blurred and dimmed, with the same three-line title.

    The text sits 6 px apart in the two views (it floats in front of the screen), as stereo
    title cards do; both views must be rejected.
    """
    lines = ["RIDE", "A STEREO", "JOURNEY"]
    views = ("motorcycle_left", "motorcycle_right")
    left, right = (dimmed(photo(view), blur=True) for view in views)
    kwargs = {"font": DUPLEX, "scale": 1.6, "centre_y": FRAME_H // 2}
    return draw_lines(left, lines, dx=3, **kwargs), draw_lines(right, lines, dx=-3, **kwargs)


# --- ordinary scenes with a little text: must be kept -------------------------------------


SUBTITLE_LINES = ("I think we should head back before it gets dark.", "No, wait. Look at that.")


def scene_subtitle(name: str = "astronaut", n_lines: int = 1) -> Frame:
    """A photo with long burnt-in subtitle lines (SIMPLEX 0.8, outlined) near the bottom."""
    lines = SUBTITLE_LINES[:n_lines]
    centre_y = FRAME_H - 30 - 20 * (n_lines - 1)
    return draw_lines(
        photo(name), lines, font=SIMPLEX, scale=SUBTITLE_SCALE, centre_y=centre_y, outline=True
    )


def scene_watermark(name: str = "coffee") -> Frame:
    """A photo with a small broadcaster watermark (SIMPLEX 0.6) in the top-right corner."""
    out = photo(name).copy()
    cv2.putText(out, "3D TV HD", (FRAME_W - 120, 30), SIMPLEX, 0.6, WHITE, 2, cv2.LINE_AA)
    return out


def scene_copyright(name: str = "rocket") -> Frame:
    """A photo with a small copyright line (SIMPLEX 0.45) in the bottom-left corner."""
    out = photo(name).copy()
    text = "(c) 2013 Example Studios. All rights reserved."
    cv2.putText(out, text, (12, FRAME_H - 12), SIMPLEX, 0.45, WHITE, 1, cv2.LINE_AA)
    return out


def scene_sign(name: str = "chelsea") -> Frame:
    """A photo with a small shop sign in the scene: a 120x44 light plate with dark text."""
    out = photo(name).copy()
    x, y, w, h = 470, 40, 120, 44
    cv2.rectangle(out, (x, y), (x + w, y + h), (235, 230, 210), thickness=-1)
    cv2.rectangle(out, (x, y), (x + w, y + h), (60, 40, 20), thickness=2)
    cv2.putText(out, "CAFE", (x + 18, y + 32), DUPLEX, 1.0, (60, 40, 20), 2, cv2.LINE_AA)
    return out


PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "motorcycle_left")

TITLE_CARDS: dict[str, Callable[[], Frame]] = {
    "title_black_one_line": title_black_one_line,
    "title_black_three_lines": title_black_three_lines,
    "title_dimmed_coffee": title_dimmed_coffee,
    "title_blurred_rocket": title_blurred_rocket,
    "title_plain_colour": title_plain_colour,
    "title_stereo_left": lambda: title_stereo_pair()[0],
    "title_stereo_right": lambda: title_stereo_pair()[1],
}

NON_TITLES: dict[str, Callable[[], Frame]] = {
    **{f"plain_{name}": (lambda name=name: photo(name)) for name in PHOTOS},
    "subtitle_astronaut": scene_subtitle,
    "subtitle_motorcycle": lambda: scene_subtitle("motorcycle_left"),
    "watermark_coffee": scene_watermark,
    "copyright_rocket": scene_copyright,
    "sign_chelsea": scene_sign,
}


def short_title() -> Frame:
    """A one-line, seven-character title on black (DUPLEX scale 2.0, ~44 px cap height)."""
    return draw_lines(black(), ["THE END"], font=DUPLEX, scale=2.0, centre_y=FRAME_H // 2)


# Measured for the threshold report but not asserted: text area alone cannot tell these apart
# from their opposite class (see tests/test_text.py).
BORDERLINE: dict[str, Callable[[], Frame]] = {
    "short_title_one_line": short_title,
    "subtitle_two_lines": lambda: scene_subtitle("astronaut", n_lines=2),
}
