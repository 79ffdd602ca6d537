# The quadmpc controller as an out-of-tree controller of the Crazyflie firmware.
#
# First write the export (C sources of quadmpc's controller, float32) into src/export:
#     make -f export.mk
# then build against a checkout of bitcraze/crazyflie-firmware (README.md):
#     make CRAZYFLIE_BASE=/path/to/crazyflie-firmware
CRAZYFLIE_BASE ?= ../../../crazyflie-firmware

OOT_CONFIG := $(PWD)/app-config

EXTRA_CFLAGS += -I$(PWD)/src -I$(PWD)/src/export -I$(PWD)/src/export/daqp/include

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
