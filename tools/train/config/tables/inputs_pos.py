# The input ablation's Pos column: the Transformer with only these features (model.FeatureBuilder).
features = ('pos',)
