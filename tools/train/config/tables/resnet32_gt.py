# ResNet32 on windows drawn on the plane of the ground-truth normal: the paper renders either normal
# and does not say which its table used; this is the other (an upper bound: no receiver has it).
arch = "resnet32"
normal_source = "gt"
