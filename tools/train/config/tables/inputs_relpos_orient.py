# The input ablation's RelPos + Orient column: the Transformer with only these features (model.FeatureBuilder).
features = ('relpos', 'orient')
