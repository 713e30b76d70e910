# The ViT column of the comparison table (train_images.py): a small ViT (8 px patches, d_model 64,
# 4 layers) on each window drawn on the plane of its estimated (PCA) normal.
arch = "vit"
normal_source = "pca"
