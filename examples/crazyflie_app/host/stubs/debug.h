/* Host stub of the firmware's debug.h: DEBUG_PRINT goes nowhere. */
#pragma once
#define DEBUG_PRINT(...) ((void)0)
