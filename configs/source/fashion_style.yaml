# Synthetic FashionMNIST-like garments (10 classes), shaded and textured.
name: fashion_style
display_scale: [0.75, 1.0]
display_shift: 0.05
