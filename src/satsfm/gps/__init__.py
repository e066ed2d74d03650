"""Phone GPS as a hypothesis source: each photo's EXIF fix as one position-only hypothesis, pooled with
the cross-view ones in the consensus (``--backend gps``, ``classical+gps``)."""
