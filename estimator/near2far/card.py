"""The model card of a near-to-far checkpoint, made from what the checkpoint records.

:func:`render_card` writes one layout (:data:`CARD_TEMPLATE`): what the model maps, the data it was trained on,
the recipe, its training result next to the constant's, then the fixed intended use and limits
(:data:`USE_AND_LIMITS`). ``stability-nav near2far train`` writes it beside the checkpoint as ``<stem>.md``; the
same checkpoint always gives the same card.
"""

from __future__ import annotations

from stability_nav.estimator.near2far.model import Near2FarModel

#: The closing paragraphs, the same for every near-to-far model.
USE_AND_LIMITS = """\
**Intended use.** A prior stability cost map over ground the robot has sensed but not driven: `stability-nav
costmap build --near2far MODEL --elevation MAP` fills every speed level, NaN where the elevation is unknown, and
`--path-labels` layers the path labels of ground already driven over it (observed cells override the prior).

**Limits.** Trained in simulation on the labels of the stability estimator (its predicted instability, not a
measurement), for straight driving: windows turning faster than the pairing's limit were left out, so the model
knows nothing of turning. It sees the shape of the sensed ground (slopes between neighbouring cells of an
axis-aligned patch), not friction, softness or colour: two grounds of one shape and different grip look the same.
Heading-agnostic by construction. Other cell sizes are refused; other sensors, mounts and terrains than the
training drives' need new drives and training.
"""

CARD_TEMPLATE = (
    """\
# Model card: near-to-far stability model (`{name}`)

**What it is.** A fully convolutional network mapping a {p} x {p} cell elevation patch ({side:g} m square at
{res:g} m cells around a cell; NaN = not sensed, fed as masks) and a speed (m/s) to the instability in [0, 1] that
the stability estimator predicts for driving over the cell at that speed. It reads slopes between neighbouring
cells, never absolute heights; with under {known:.0%} of the patch sensed the prediction is unknown (NaN). Load it
with `stability_nav.estimator.near2far.model.load_near2far(path)`.

**Data.** {samples} labelled cells from {drives} simulated drives on maps {seeds} (classes {classes}); label
`{label}` ({label_source}); each patch from the range scans taken up to the last instant the robot was
{lookahead:g} m from the cell (look-ahead); windows slower than {min_speed:g} m/s or turning faster than
{max_yaw:g} rad/s left out. Speed levels {levels} m/s; mean label per level {level_means} (the instability to
expect of ground of unknown kind: the prior of unsensed cells).

**Recipe.** Trunk {channels} channels, head {hidden}; {epochs} epochs, batch {batch}, Adam lr {lr:g}, weight decay
{wd:g}, seed {seed}, {augment}; slopes divided by {slope_scale:.4g} and clipped to +-{slope_clip:g}.

**Training result.** Final training MSE {loss:.4g} against the label variance {variance:.4g} (the constant's MSE).

"""
    + USE_AND_LIMITS
)


def render_card(model: Near2FarModel, name: str) -> str:
    """The card's markdown for a model saved as ``name``."""
    tr, td, spec = model.training, model.training_data, model.spec
    pairing = td.get("pairing") or {}
    p = model.patch_cells
    return CARD_TEMPLATE.format(
        name=name,
        p=p,
        side=p * spec.resolution_m,
        res=spec.resolution_m,
        known=spec.min_known_fraction,
        samples=td.get("samples", "?"),
        drives=td.get("drives", "?"),
        seeds=td.get("map_seeds", []),
        classes=", ".join(td.get("classes") or []) or "unrecorded",
        label=td.get("label", "instability"),
        label_source=td.get("label_source") or "source unrecorded",
        lookahead=float(pairing.get("lookahead_m", float("nan"))),
        min_speed=float(pairing.get("min_speed_mps", float("nan"))),
        max_yaw=float(pairing.get("max_yaw_rate_radps", float("nan"))),
        levels=list(spec.speed_levels_mps),
        level_means=_level_means_text(td.get("label_level_means")),
        channels=model.net.channels,
        hidden=model.net.hidden,
        epochs=tr.get("epochs", "?"),
        batch=tr.get("batch_size", "?"),
        lr=float(tr.get("lr", float("nan"))),
        wd=float(tr.get("weight_decay", float("nan"))),
        seed=tr.get("seed", "?"),
        augment="the square's 8 symmetries as augmentation" if tr.get("augment") else "no augmentation",
        slope_scale=spec.slope_scale,
        slope_clip=spec.slope_clip,
        loss=float(tr.get("final_loss", float("nan"))),
        variance=float(td.get("label_variance", float("nan"))),
    )


def _level_means_text(means) -> str:
    if not means:
        return "unrecorded"
    return " / ".join("-" if m is None else f"{m:.3f}" for m in means)
