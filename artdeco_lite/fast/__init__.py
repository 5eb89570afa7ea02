"""CPU fast paths for the detailizer: bf16 + channels_last_3d kernels, crop to the mask, sparse fine layers.
Same numbers as the plain path up to bf16 rounding (tests compare them).
"""
