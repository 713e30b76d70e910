# The input ablation's RelPos column: the Transformer with only these features (model.FeatureBuilder).
features = ('relpos',)
