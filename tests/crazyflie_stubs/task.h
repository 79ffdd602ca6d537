/* Stand-in for FreeRTOS's task.h (see README.md): the one call app_main.c makes. */
#ifndef INC_TASK_H
#define INC_TASK_H
#include "FreeRTOS.h"
void vTaskDelay(const TickType_t xTicksToDelay);
#endif
