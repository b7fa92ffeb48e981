# The paper mixes MNIST and FashionMNIST; labels of the second component are offset by 10.
# components: {name: weight} or a list of {name: ..., weight: ..., <options>}
# (e.g. [{name: mnist, weight: 0.5, root: data}, {name: fashion_mnist, weight: 0.5, root: data}]).
name: mix
components:
  mnist_style: 0.5
  fashion_style: 0.5
