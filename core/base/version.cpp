#include "core/base/version.h"

namespace dice {

// DICE_VERSION is defined for this file alone, so a new version recompiles one file.
const char* version() { return DICE_VERSION; }

}  // namespace dice
