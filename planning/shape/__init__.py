"""Global shape descriptors (Section IV-B.3): multi-view depth renders, a multi-view CNN
trained from scratch, PCA to psi(O) in R^100, and the D2 shape distribution as a baseline."""

from planning.shape.d2 import d2_descriptor
from planning.shape.model import PSI_DIM, ShapeModel, ShapeReport, shape_feature
from planning.shape.views import ViewConfig, render_views

__all__ = ["PSI_DIM", "ShapeModel", "ShapeReport", "ViewConfig", "d2_descriptor", "render_views", "shape_feature"]
