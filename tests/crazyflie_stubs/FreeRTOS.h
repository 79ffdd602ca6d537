/* Stand-in for FreeRTOS.h as the firmware's app layer sees it (see README.md): tick type and M2T. */
#ifndef INC_FREERTOS_H
#define INC_FREERTOS_H
#include <stdint.h>
typedef uint32_t TickType_t;
#define M2T(X) ((TickType_t)(X))   /* the firmware's configTICK_RATE_HZ is 1000 */
#endif
