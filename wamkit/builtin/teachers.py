"""Built-in teachers (frozen target extractors): the ``lk-tracker`` point tracker and the
``dinov2`` / ``efficientnet-lite0`` patch-feature teachers (see :mod:`wamkit.teachers`)."""

from __future__ import annotations

from ..hookspecs import hookimpl
from ..teachers import DINOv2Teacher, EfficientNetLite0Teacher, LKTracker


@hookimpl
def register_teachers(register):
    register(LKTracker)
    register(DINOv2Teacher)
    register(EfficientNetLite0Teacher)
