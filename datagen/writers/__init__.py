"""Writers of the producer that are not the dataset contract itself: USD scenes and models (``usd``).

BOP folders, shards and models live in the ``dataset`` layer.
"""
