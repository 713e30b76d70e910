# The paper's 3DTrajDecoder, all three inputs and all four heads: the Transformer column of the
# comparison table and the Default column of both ablation tables (one run serves the three).
arch = "transformer"
features = ("pos", "relpos", "orient")
w_cls = 1.0
w_seg = 1.0
w_size = 1.0
w_normal = 1.0
