"""Where each part of the upstream data lies below a data root: one object names every place.

A data root holds one folder per dataset (see :mod:`.store`):

- ``merl_nbrdf/``: the neural reconstructions of the 100 MERL BRDFs, one ``.h5`` per material;
- ``serrano2016/``: Serrano et al. 2016, with ``surveys/`` (the raw ratings), ``projections_Lab/``
  (the coordinates they published) and ``names.txt`` / ``attributes.txt`` beside them.

Code that reads the data asks an :class:`Upstream` for the folder it needs instead of joining names.
Stdlib only; never imports bpy.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DATASETS", "NBRDF", "SERRANO", "Upstream"]

#: The datasets' folder names below a data root (also their names in ``manifest.json`` and on the command line).
NBRDF = "merl_nbrdf"
SERRANO = "serrano2016"
DATASETS = (NBRDF, SERRANO)

# Folders inside serrano2016/ (the published coordinates' loader takes a serrano2016 folder too).
SURVEYS = "surveys"
PUBLISHED = "projections_Lab"


@dataclass(frozen=True)
class Upstream:
    """The upstream data below one data root: each dataset's folder and the places inside them.

    Only paths: nothing is checked or read here (:func:`.store.resolve_data_dir` finds a root that
    holds the datasets; ``Upstream(resolve_data_dir(...))`` names what is inside it).
    """

    root: Path

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    def dataset_dir(self, dataset: str) -> Path:
        """The folder of one dataset below the root (``merl_nbrdf``, ``serrano2016``; the manifest says which exist)."""
        return self.root / dataset

    def dataset_dirs(self, datasets=DATASETS) -> list[Path]:
        """The folders of several datasets, e.g. for refusing an output inside any of them."""
        return [self.dataset_dir(name) for name in datasets]

    @property
    def nbrdf_dir(self) -> Path:
        """The neural MERL reconstructions (``merl_nbrdf/``), one ``.h5`` per material."""
        return self.dataset_dir(NBRDF)

    @property
    def serrano_dir(self) -> Path:
        """The Serrano et al. 2016 dataset (``serrano2016/``): surveys, published coordinates, stimulus lists."""
        return self.dataset_dir(SERRANO)

    @property
    def surveys_dir(self) -> Path:
        """The raw survey files (``serrano2016/surveys/*.json``)."""
        return self.serrano_dir / SURVEYS

    @property
    def published_dir(self) -> Path:
        """The published coordinates (``serrano2016/projections_Lab/*.mat``)."""
        return self.serrano_dir / PUBLISHED
