# The input ablation's Orient column: the Transformer with only these features (model.FeatureBuilder).
features = ('orient',)
