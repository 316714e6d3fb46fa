// Placeholder; the warping-kernel tests land here.
