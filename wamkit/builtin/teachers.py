"""Built-in teachers (frozen target extractors): the ``lk-tracker`` and ``cotracker3`` point
trackers and the ``dinov2`` / ``efficientnet-lite0`` patch-feature teachers (see
:mod:`wamkit.teachers`, :mod:`wamkit.teachers_cotracker`)."""

from __future__ import annotations

from ..hookspecs import hookimpl
from ..teachers import DINOv2Teacher, EfficientNetLite0Teacher, LKTracker
from ..teachers_cotracker import CoTracker3Teacher


@hookimpl
def register_teachers(register):
    register(LKTracker)
    register(CoTracker3Teacher)
    register(DINOv2Teacher)
    register(EfficientNetLite0Teacher)
