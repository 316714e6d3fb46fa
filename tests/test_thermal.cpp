// Placeholder; the data-layer tests land here.
