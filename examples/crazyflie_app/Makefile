# Out-of-tree Crazyflie app flying a quad_gym export from the controller hook.
#
#   quad-gym export pid --format c --rate 500 \
#       --vehicle '{"preset": "crazyflie2", "rotor_spin": [-1, 1, -1, 1]}' --out src/entrant
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware QG_ENTRANT=qg_pid
#   make cload            # flash over the radio (or: make flash)
#
# QG_ENTRANT is the export's prefix (its PREFIX.c / PREFIX.h in src/entrant).
CRAZYFLIE_BASE ?= ../../../crazyflie-firmware
QG_ENTRANT ?= qg_pid

OOT_CONFIG := $(PWD)/app-config
EXTRA_CFLAGS += -I$(PWD)/src/entrant -DQG_ENTRANT_SOURCE='"$(QG_ENTRANT).c"'

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
