# The input ablation's Pos + Orient column: the Transformer with only these features (model.FeatureBuilder).
features = ('pos', 'orient')
