"""Perception: neural predicates and pose estimators from vision (RGB-D) and force (F/T)."""
