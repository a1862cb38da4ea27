"""The paper's baselines on the fluonerf data format: W-NeRF (white light + white balance) and
RGB-NeRF (one independent radiance field per primary, composed linearly)."""
