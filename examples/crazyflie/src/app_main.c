/* app_main.c -- the app layer's entry point; the controller itself is quadmpc_controller.c. */
#include "app.h"
#include "FreeRTOS.h"
#include "task.h"

void appMain(void)
{
    while (1) {
        vTaskDelay(M2T(2000));
    }
}
