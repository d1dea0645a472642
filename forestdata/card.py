"""Cards from the templates in ``cards/`` (installed as ``forestdata.cards``): ``template``
loads one (the dataset card here, the model card in ``forestdata.models.rssm_train``);
``dataset_card`` renders the ``README.md`` of a dataset root.

The dataset card holds what lerobot's own card helper
(``lerobot.datasets.utils.create_lerobot_dataset_card``, run by ``push_to_hub``) writes: the
YAML header (``license``, ``task_categories: [robotics]``, the ``LeRobot`` tag, ``configs``
over ``data/*/*.parquet``), the LeRobot line, homepage / paper / licence, the dataset structure
(``meta/info.json``) and a citation, beside forestdata's own sections."""

from __future__ import annotations

import json
from importlib.resources import files
from string import Template

from forestdata import __version__
from forestdata.schema import (
    FPS,
    MODALITIES,
    Feature,
    Schema,
    availability_fraction,
    part_label,
)


def template(name: str) -> Template:
    """The card template ``cards/<name>`` (``dataset_card.md``, ``model_card.md``), read from the
    installed package ``forestdata.cards``."""
    return Template(files("forestdata.cards").joinpath(name).read_text())


#: What lerobot's card writes where a field is not known.
MORE_INFORMATION = "[More Information Needed]"


def dataset_card(
    meta: dict,
    *,
    license: str = "apache-2.0",
    robot_type: str = "husky",
    description: str = "",
    info: dict | None = None,
    homepage: str = "",
    paper: str = "",
    citation_bibtex: str = "",
) -> str:
    """Render the dataset card from the forestdata episode metadata and lerobot's
    ``meta/info.json`` (``info``, shown as the dataset structure, as lerobot's card does)."""
    episodes = meta["episodes"]
    schema = Schema.from_dict(meta["schema"])
    frames = sum(e["num_frames"] for e in episodes)
    avail = availability_fraction(episodes)
    grid = schema.heightmap
    structure = (
        f"[meta/info.json](meta/info.json):\n```json\n{json.dumps(info, indent=4)}\n```"
        if info
        else MORE_INFORMATION
    )
    return template("dataset_card.md").substitute(
        license=license,
        homepage=homepage or MORE_INFORMATION,
        paper=paper or MORE_INFORMATION,
        citation_bibtex=citation_bibtex or MORE_INFORMATION,
        dataset_structure=structure,
        repo_id=meta["repo_id"],
        description=description or "Multimodal off-road robot episodes.",
        codebase_version=meta["codebase_version"],
        fps=FPS,
        version=__version__,
        robot_type=robot_type,
        num_episodes=len(episodes),
        num_trajectories=len({e["trajectory"] for e in episodes}),
        parts_note=_parts_note(meta.get("max_episode_frames")),
        sites=", ".join(sorted({e["site"] for e in episodes})),
        duration_min=f"{frames / FPS / 60:.1f}",
        num_frames=frames,
        with_truth="yes" if schema.with_truth else "no",
        heightmap_cells=grid.cells,
        heightmap_size_m=f"{grid.size_m:g}",
        heightmap_cell_cm=f"{100 * grid.cell_m:.3g}",
        availability_rows="\n".join(f"| {m} | {avail[m]:.3f} |" for m in MODALITIES),
        episode_rows="\n".join(
            f"| {e['episode_index']} | {e['trajectory']} | {part_label(e)} | {e['site']} "
            f"| {e['duration_s']:.1f} "
            f"| {e['quality']['heightmap_coverage']:.3f} | {_source_state(e)} |"
            for e in episodes
        ),
        feature_rows="\n".join(
            f"| `{f.key}` | {f.dtype} | {_shape(f)} | {f.unit} | {f.description} |"
            for f in schema.features.values()
        ),
    )


def _source_state(episode: dict) -> str:
    """The state of an episode's bags as read by the converter (``quality.input``): intact,
    or cut short / damaged with the seconds recovered; then the streams whose header clock was
    shifted onto the reference clock, with the shift (``quality.input.clock``)."""
    q = episode["quality"].get("input", {})
    damaged = q.get("damaged_files", [])
    state = "intact"
    if damaged:
        what = "cut short" if q.get("truncated") else "damaged"
        state = f"{what}, {q.get('recovered_s', 0.0):.1f} s recovered"
    topics = q.get("clock", {}).get("topics", {}).values()
    shifted = [f"{t['role']} {t['shift_s']:+.2f} s" for t in topics if t.get("shift_s")]
    if shifted:
        state += f"; clock shifted: {', '.join(shifted)}"
    return state


def _shape(f: Feature) -> str:
    return f"{tuple(f.shape)}, stored flat {f.stored_shape}" if f.flat else str(tuple(f.shape))


def _parts_note(max_frames: int | None) -> str:
    if not max_frames:
        return ""
    return (
        f"; a trajectory longer than {max_frames / FPS / 60:g} minutes is written as consecutive "
        'LeRobot episodes ("parts", same trajectory name; `forestdata.load_episodes` joins '
        "them back)"
    )
