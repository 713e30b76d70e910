# The input ablation's Pos + RelPos column: the Transformer with only these features (model.FeatureBuilder).
features = ('pos', 'relpos')
