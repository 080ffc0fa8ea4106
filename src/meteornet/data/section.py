"""The ``data`` section of a run configuration (:class:`DataConfig`): data's own, so that a
dataset builder receives it without importing the run's configuration."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from ..utils.schema import check_section
from ..utils.schema import opt as _opt


@dataclass
class DataConfig:
    name: str | None = None
    root: str | None = None  # folder of a prepared real dataset
    train_size: int | None = _opt(None, min=1)  # generated datasets: sequences per split
    val_size: int | None = _opt(None, min=1)
    test_size: int | None = _opt(None, min=1)
    data_seed: int = 0  # which generated dataset (independent of the training seed)
    ignore_index: int = -1  # seg: the label of points left out of the loss and the metrics
    params: dict = _opt({})  # the dataset's own options (e.g. num_points, noise)
    clip_stride: int = _opt(1, min=1)  # classification: training clips of num_frames frames at this stride
    augment: dict = _opt({})  # see meteornet.data.pipeline.transforms.Augment
    cache: str = "memory"  # memory | none | a folder (items written once, read after)
    # real datasets' training points: a fresh subset per epoch (the originals) | fixed
    resample: Literal["epoch", "fixed"] = _opt("epoch", say="'epoch' (a fresh point subset per epoch) or 'fixed'")
    # chained-flow grouping's input: the dataset's own flows | estimated from the clouds by ICP
    backward_flow: Literal["given", "icp"] = _opt("given", say="'given' (the dataset's) or 'icp' (estimated by ICP)")
    # the items' per-point features: kept | dropped (a network of xyz only on data that has them)
    features: Literal["keep", "drop"] = _opt("keep", say="'keep' or 'drop' (xyz only: model.in_channels=0)")
    # scene flow of 2 or 3 frames: the ego motion kept in the frames | removed (every frame moved
    # into the reference frame's coordinates: in training by the items' own motion, in predict /
    # eval by ICP's on the scans; the network learns the objects' motion; meteornet.data.pipeline.ego)
    flow_ego: Literal["keep", "remove"] = _opt("keep", say="'keep' or 'remove' (the ego motion, measured by ICP at inference)")

    @classmethod
    def from_dict(cls, section: dict[str, Any]) -> "DataConfig":
        """A ``data`` section (a plain dict, as a checkpoint stores it) over the defaults,
        every key checked (:func:`meteornet.utils.schema.check_section`)."""
        check_section(cls, section, "data.")
        return cls(**{**asdict(cls()), **section})
