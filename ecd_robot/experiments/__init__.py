"""Experiments at scale: sweeps of training runs on Ray and reports from run directories."""
