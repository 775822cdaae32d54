"""predictors: the reaction-predictor interface, registry and the HMM / MDN / IRL predictors."""
