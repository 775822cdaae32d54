"""Prediction queries: host plans, the target's reaction prototypes, criticality, query and
sample building (labelling) and the what-if API that asks a predictor about host plans."""
