# Writes quadmpc's C export into $(EXPORT) with the Kbuild files the firmware's build needs.
#     make -f export.mk [VEHICLE=crazyflie] [QUADMPC=quadmpc] [EXPORT=src/export]
QUADMPC ?= quadmpc
VEHICLE ?= crazyflie
EXPORT ?= src/export

# DAQP's allocations go to the export's static arenas (forced include, as quadmpc's own builds
# do); the firmware builds with -Werror, which DAQP's sources are not written for;
# -std=c99 and -ffp-contract=off build and round it as quadmpc's host and Cortex-M4 builds of the
# export do (the firmware's gnu dialect declares newlib's finite(), which the export defines).
.PHONY: export
export:
	$(QUADMPC) export-c --controller proposed --vehicle $(VEHICLE) --float32 --out $(EXPORT)
	printf '%s\n' 'ccflags-y += -std=c99 -ffp-contract=off' \
	  "obj-y += $$(cd $(EXPORT) && ls *.c | sed 's/\.c$$/.o/' | tr '\n' ' ')" 'obj-y += daqp/' > $(EXPORT)/Kbuild
	printf '%s\n' 'obj-y += src/' > $(EXPORT)/daqp/Kbuild
	printf '%s\n' 'ccflags-y += -std=c99 -ffp-contract=off -Wno-error -include qm_daqp_alloc.h' \
	  "obj-y += $$(cd $(EXPORT)/daqp/src && ls *.c | sed 's/\.c$$/.o/' | tr '\n' ' ')" > $(EXPORT)/daqp/src/Kbuild
