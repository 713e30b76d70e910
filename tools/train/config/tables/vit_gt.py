# The ViT on windows drawn on the plane of the ground-truth normal (see resnet32_gt.py).
arch = "vit"
normal_source = "gt"
