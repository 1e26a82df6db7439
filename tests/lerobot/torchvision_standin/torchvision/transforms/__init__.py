"""The stand-in's ``transforms`` (see the package doc): present for the import, never called."""


class ToTensor:
    def __init__(self, *a, **kw):
        raise RuntimeError("torchvision stand-in: transforms.ToTensor (image features) is not available here; "
                           "the dataset's cameras should be video features")
