"""Built-in teachers (frozen target extractors): the ``lk-tracker`` and ``cotracker3`` point
trackers and the ``dinov2`` / ``efficientnet-lite0`` patch-feature teachers (see
:mod:`wamkit.components.teachers.classic`, :mod:`wamkit.components.teachers.cotracker`)."""

from __future__ import annotations

from wamkit.components.teachers.classic import DINOv2Teacher, EfficientNetLite0Teacher, LKTracker
from wamkit.components.teachers.cotracker import CoTracker3Teacher
from wamkit.core.hookspecs import hookimpl


@hookimpl
def register_teachers(register):
    register(LKTracker)
    register(CoTracker3Teacher)
    register(DINOv2Teacher)
    register(EfficientNetLite0Teacher)
