"""psi(O) in R^100: the trained multi-view CNN, its view layout and PCA, as one saved model.

``fit_shape_model`` trains the network on the training objects' renders,
fits PCA on their max-pooled hidden layer, and measures 1-NN category
accuracy of held-out objects against the training objects for psi and for
the D2 baseline. ``shape_feature(obj, model)`` embeds a new object. The
model is stored in an HDF5 group (``save`` / ``load``), inside the database.

Views are quantised to uint8 before they enter the network, in both
paths, and embedded on one thread, so the psi of a database object equals
``shape_feature`` of its prepared object to float rounding.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import h5py
import numpy as np
import torch
from scipy.spatial import cKDTree

from planning.mesh import PreparedObject
from planning.shape.mvcnn import MVCNN, NetConfig, TrainConfig, pooled_features, train_mvcnn
from planning.shape.pca import PCA, fit_pca
from planning.shape.views import ViewConfig, dequantise, quantise, render_views

PSI_DIM = 100


@dataclass
class ShapeModel:
    """A trained MV-CNN (eval mode) with the views it expects, its class names and the PCA to psi."""

    net: MVCNN
    net_config: NetConfig
    views: ViewConfig
    classes: tuple[str, ...]
    pca: PCA
    dropout: float = 0.3

    def embed(self, views: np.ndarray, threads: int = 1) -> np.ndarray:
        """psi (N, 100) of uint8 views (N, V, S, S) rendered with ``self.views``."""
        return self.pca.transform(pooled_features(self.net, dequantise(views), threads=threads))

    def save(self, group: h5py.Group) -> None:
        """Write into an (empty) HDF5 group: network/<parameter> datasets, pca/*, JSON attributes."""
        group.attrs["net_config"] = json.dumps(dataclasses.asdict(self.net_config))
        group.attrs["views"] = json.dumps(dataclasses.asdict(self.views))
        group.attrs["classes"] = json.dumps(list(self.classes))
        group.attrs["dropout"] = self.dropout
        net = group.create_group("network")
        for key, value in self.net.state_dict().items():
            net.create_dataset(key, data=value.numpy())
        pca = group.create_group("pca")
        pca.create_dataset("mean", data=self.pca.mean)
        pca.create_dataset("components", data=self.pca.components)
        pca.create_dataset("explained_variance", data=self.pca.explained_variance)
        pca.attrs["n_output"] = self.pca.n_output

    @classmethod
    def load(cls, group: h5py.Group) -> "ShapeModel":
        """Read a model written by :meth:`save`."""
        net_config = NetConfig(**{k: tuple(v) if isinstance(v, list) else v
                                  for k, v in json.loads(group.attrs["net_config"]).items()})
        views = ViewConfig(**{k: tuple(v) if isinstance(v, list) else v
                              for k, v in json.loads(group.attrs["views"]).items()})
        classes = tuple(json.loads(group.attrs["classes"]))
        dropout = float(group.attrs["dropout"])
        net = MVCNN(len(classes), views.image_size, net_config, dropout)
        net.load_state_dict({k: torch.as_tensor(np.asarray(d)) for k, d in group["network"].items()})
        net.eval()
        p = group["pca"]
        pca = PCA(np.asarray(p["mean"]), np.asarray(p["components"]), np.asarray(p["explained_variance"]),
                  int(p.attrs["n_output"]))
        return cls(net, net_config, views, classes, pca, dropout)


def object_views(obj: PreparedObject, views: ViewConfig) -> np.ndarray:
    """The stored form of an object's renders: uint8 (V, S, S)."""
    return quantise(render_views(obj.mesh, views))


def shape_feature(obj: PreparedObject, model: ShapeModel) -> np.ndarray:
    """psi(O) (100,) of a prepared object (its mesh in the principal frame), deterministic."""
    return model.embed(object_views(obj, model.views)[None])[0]


@dataclass(frozen=True)
class ShapeReport:
    """1-NN category accuracy of held-out objects against the training objects, for psi and D2;
    the training losses and seconds; how many objects were in each split."""

    psi_accuracy: float
    d2_accuracy: float
    n_train: int
    n_held_out: int
    losses: tuple[float, ...]
    seconds: float


def nearest_neighbour_accuracy(query: np.ndarray, query_labels, gallery: np.ndarray, gallery_labels) -> float:
    """Fraction of query rows (Nq, d) whose nearest gallery row (Ng, d) (Euclidean) has the same label."""
    if not len(query):
        return float("nan")
    _, idx = cKDTree(gallery).query(query, k=1)
    return float(np.mean(np.asarray(gallery_labels)[idx] == np.asarray(query_labels)))


def fit_shape_model(views: np.ndarray, labels: np.ndarray, classes: tuple[str, ...], view_config: ViewConfig,
                    train_mask: np.ndarray, d2: np.ndarray, train: TrainConfig = TrainConfig(),
                    net_config: NetConfig = NetConfig(), progress=None) -> tuple[ShapeModel, ShapeReport]:
    """Train on the objects where train_mask (N,) is true, fit PCA on their pooled features, and
    report held-out 1-NN accuracy. views: uint8 (N, V, S, S); labels (N,) indices into classes;
    d2: (N, bins) D2 descriptors for the baseline."""
    train_mask = np.asarray(train_mask, dtype=bool)
    result = train_mvcnn(views[train_mask], labels[train_mask], len(classes), train, net_config, progress)
    pooled = pooled_features(result.net, dequantise(views))
    pca = fit_pca(pooled[train_mask], PSI_DIM)
    model = ShapeModel(result.net, net_config, view_config, classes, pca, train.dropout)
    psi = pca.transform(pooled)
    held = ~train_mask
    report = ShapeReport(
        psi_accuracy=nearest_neighbour_accuracy(psi[held], labels[held], psi[train_mask], labels[train_mask]),
        d2_accuracy=nearest_neighbour_accuracy(d2[held], labels[held], d2[train_mask], labels[train_mask]),
        n_train=int(train_mask.sum()), n_held_out=int(held.sum()), losses=tuple(result.losses),
        seconds=result.seconds)
    return model, report
