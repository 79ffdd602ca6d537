/* Host stand-in for the firmware's physicalConstants.h (see README.md). */
#ifndef PHYSICAL_CONSTANTS_H
#define PHYSICAL_CONSTANTS_H
#define GRAVITY_MAGNITUDE (9.81f)
#endif
