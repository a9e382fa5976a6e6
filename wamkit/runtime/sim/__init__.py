"""Simulators wamkit records from and evaluates in."""
