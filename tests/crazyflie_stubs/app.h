/* Stand-in for the firmware's app_api/app.h (see README.md): the app layer's entry point. */
#ifndef __APP_H__
#define __APP_H__
void appMain(void);
#endif
