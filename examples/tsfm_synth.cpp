// Placeholder; the synthetic-world renderer's command line lands here.
int main() { return 0; }
