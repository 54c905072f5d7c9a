"""IMPLANT training pipeline: SAC expert, demonstrations, BC, GAIL, exported as implant_core model bundles."""
