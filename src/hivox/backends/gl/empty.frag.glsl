#version 450
// Fragment processing disabled (the paper's Table 1 experiment): fragments
// are generated and dropped; nothing is written.
void main()
{
}
