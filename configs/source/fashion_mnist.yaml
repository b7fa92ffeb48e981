# Real FashionMNIST from the raw IDX files in <root>/FashionMNIST/raw/ (torchvision layout).
# Nothing is downloaded unless download=true. Splits: train = train file minus a
# held-out tail (val_fraction), val = that tail, test = the t10k file.
name: fashion_mnist
root: data
download: false
val_fraction: 0.08333333333333333
display_scale: [0.75, 1.0]
display_shift: 0.05
