"""The reporting layer: the ``Reporter`` (table.md, TensorBoard, figures), the figure index, and one
module per experiment that builds its tables from its metrics."""
