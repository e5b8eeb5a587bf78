/* Host stub of FreeRTOS's task.h: appMain's sleep. */
#pragma once
#include "FreeRTOS.h"
static inline void vTaskDelay(TickType_t ticks) { (void)ticks; }
