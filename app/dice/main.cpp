#include <cstdio>

int main(int argc, char** argv) {
  std::fprintf(stderr, "dice: no commands yet\n");
  return 2;
}
