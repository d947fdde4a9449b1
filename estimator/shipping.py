"""Shipping a checkpoint as the package's default estimator, with its model card.

>>> card = CardFacts(model="IMUNet (...) mapping", c3_max=106.6, data="...", recipe=("Recipe", "..."),
...                  results=("Generalisation", "(...):\n\n| table |"))
>>> ship_default("runs/x/imunet.pt", card)     # -> weights/default.pt and weights/MODEL_CARD.md

The card has one layout (:data:`CARD_TEMPLATE`): the title, what the model is and what it maps (the window
sentence and the C3_max it scales by), the data, the training recipe, the results, then the fixed intended use
and limits (:data:`USE_AND_LIMITS`). The caller writes the paragraphs that depend on its study
(:class:`CardFacts`); :func:`render_card` and :func:`parse_card` are inverses, so a shipped card regenerates
byte for byte from the facts it was made of.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from stability_nav.errors import ModelError
from stability_nav.estimator.checkpoint import load_checkpoint
from stability_nav.estimator.runtime import default_weights_path
from stability_nav.io.atomic import atomic_path
from stability_nav.spec import WINDOW_SPEC

#: The model card's file name, beside the shipped weights.
MODEL_CARD = "MODEL_CARD.md"

#: The model card's closing paragraphs, the same for every shipped estimator.
USE_AND_LIMITS = """\
**Intended use.** A proprioceptive stability score for research: gating sensing or actuation, retrospective
labelling of traversed paths, a cost term in RL or planning, on robots of Scout 2.0's size with the same window
spec. Recompute C3_max and fine-tune on your own labelled trials before trusting absolute values.

**Limits.** Trained in simulation only: terrain, tyre, suspension and camera models are approximations
(ISO 8608 random surfaces, heightfield rocks, rigid ellipsoid tyres). Fine-tuned on straight drives, arcs up to
0.5 rad/s, S-curves, slaloms and speed steps at up to 1.5 m/s on level ground; no slopes, no manoeuvres at the
handling limits. The score is relative to this dataset's C3_max. Not a safety-rated tip-over detector.
"""

#: The card's layout; ``{...}`` are the fields of :class:`CardFacts` (``c3_max`` with 4 decimals).
CARD_TEMPLATE = (
    """\
# Model card: stability-nav default estimator (`estimator/weights/default.pt`)

**What it is.** {model} an 8 x 200 window (gyro xyz rad/s, accel xyz m/s^2 with gravity, body vx vy m/s; 200 Hz,
1 s) to a stability score in [0, 1]: the window's C3 divided by C3_max = {c3_max} (the largest C3 of its
training dataset). Load it with `stability_nav.estimator.runtime.load_default()`.

**Data.** {data}

**{recipe_heading}.** {recipe}

**{results_heading}** {results}

"""
    + USE_AND_LIMITS
)


@dataclass(frozen=True)
class CardFacts:
    """What a model card says about one shipped estimator (markdown, wrapped as the caller wants it).

    Attributes:
        model: The model, up to the verb before "an 8 x 200 window" (e.g. ``"IMUNet (...) mapping"``).
        c3_max: The C3 value a score of 1.0 stands for (the checkpoint's ``c3_max``).
        data: The data paragraph after ``**Data.**``.
        recipe: (heading, paragraph) of the training recipe, e.g. ``("Recipe", "Pretrained on ...")``.
        results: (heading, text) of the results, e.g. ``("Generalisation", "(...):\\n\\n| table |")``.
    """

    model: str
    c3_max: float
    data: str
    recipe: tuple[str, str]
    results: tuple[str, str]


def render_card(facts: CardFacts) -> str:
    """The model card's markdown."""
    return CARD_TEMPLATE.format(
        model=facts.model,
        c3_max=f"{facts.c3_max:.4f}",
        data=facts.data,
        recipe_heading=facts.recipe[0],
        recipe=facts.recipe[1],
        results_heading=facts.results[0],
        results=facts.results[1],
    )


def _card_pattern() -> re.Pattern[str]:
    fields = {"c3_max": r"(?P<c3_max>-?[0-9]+\.[0-9]{4})", "recipe_heading": r"(?P<recipe_heading>[^*\n]+)"}
    fields["results_heading"] = r"(?P<results_heading>[^*\n]+)"
    parts = re.split(r"\{(\w+)\}", CARD_TEMPLATE)
    regex = "".join(re.escape(p) if i % 2 == 0 else fields.get(p, rf"(?P<{p}>.*?)") for i, p in enumerate(parts))
    return re.compile(regex + r"\Z", re.DOTALL)


def parse_card(text: str) -> CardFacts:
    """The facts of a card written by :func:`render_card` (``c3_max`` as printed, to 4 decimals).

    Raises:
        ModelError: A card of another layout.
    """
    m = _card_pattern().match(text)
    if m is None:
        raise ModelError("The model card does not follow CARD_TEMPLATE; regenerate it with render_card.")
    g = m.groupdict()
    return CardFacts(
        g["model"],
        float(g["c3_max"]),
        g["data"],
        (g["recipe_heading"], g["recipe"]),
        (g["results_heading"], g["results"]),
    )


def ship_default(checkpoint: str | os.PathLike, card: CardFacts) -> Path:
    """Copy ``checkpoint`` to the package's default estimator and write its model card beside it.

    Args:
        checkpoint: A stability checkpoint for WINDOW_SPEC (checked before anything is written).
        card: The card's facts; its ``c3_max`` must be the checkpoint's.

    Returns:
        The shipped weights' path (``stability_nav/estimator/weights/default.pt``).

    Raises:
        ModelError: Not a stability checkpoint for WINDOW_SPEC, or a card for another C3_max.
    """
    ckpt = load_checkpoint(checkpoint, expected_spec=WINDOW_SPEC, expected_task="stability")
    if ckpt.c3_max is None or f"{ckpt.c3_max:.4f}" != f"{card.c3_max:.4f}":
        raise ModelError(
            f"The model card gives C3_max {card.c3_max!r} but checkpoint {str(checkpoint)!r} has {ckpt.c3_max!r}; "
            "make the card from the checkpoint's own training data."
        )
    dst = default_weights_path(must_exist=False)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dst) as tmp:
        shutil.copyfile(checkpoint, tmp)
    with atomic_path(dst.parent / MODEL_CARD) as tmp:
        tmp.write_text(render_card(card))
    return dst
