// Convenience header: the whole coil model library.
#pragma once

#include "coil/model/coil_system.hpp"
#include "coil/model/conventions.hpp"
#include "coil/model/decompose.hpp"
#include "coil/model/igrf.hpp"
#include "coil/model/orbit.hpp"
#include "coil/model/profile.hpp"
#include "coil/model/sensor.hpp"
#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"
