"""The surface-shape models' names (no numerics: the command line's parser reads them
without loading the fit's compiled kernels)."""

#: the models :func:`pilevision.fit.flank.fit_flank` fits (:data:`pilevision.fit.models.MODELS`)
MODEL_NAMES = ("wedge", "alonso-herrmann", "bcre", "bcre-growth")
