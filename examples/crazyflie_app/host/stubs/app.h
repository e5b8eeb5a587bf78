/* Host stub of the firmware's app.h. */
#pragma once
void appMain(void);
