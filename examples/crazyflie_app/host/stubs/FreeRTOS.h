/* Host stub of FreeRTOS.h: the tick conversion the app uses. */
#pragma once
#include <stdint.h>
typedef uint32_t TickType_t;
#define M2T(ms) ((TickType_t)(ms))
