# The ResNet column of the comparison table (train_images.py): ResNet32 on each window drawn on the
# plane of its estimated (PCA) normal, the normal a receiver has; the paper's image and normal rows
# in that column (mean E_G 25.23 in both image columns) read as the PCA baseline.
arch = "resnet32"
normal_source = "pca"
