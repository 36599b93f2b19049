"""BehaviorNet: samples of scenes (graph.py, samples.py), batching (batch.py), the network (model.py), labels from
fit and cluster files (labels.py), training (train.py), prediction and shipped checkpoints (predict.py)."""
