"""Verification: precondition and effect checks, cross-validation, the abnormal-state handler."""
