"""Pioformer trajectory predictor (paper Sec. 4): model, data reader, training, evaluation."""
