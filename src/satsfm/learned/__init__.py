"""Learned cross-view models (``satsfm[learned]``: PyTorch, timm, safetensors and the EfficientNet-Lite0
wheels): their settings (``config``, torch-free), what they see (``data``), the training samples of
posed sites (``samples``, the one reader of a site's truth), the dense retriever (``model``), its training
(``train``) and its use as the ``learned`` cross-view backend (``backend``)."""
