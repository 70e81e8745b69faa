/* STM32H743 (RM0433): 2 MiB of flash in two banks at 0x0800_0000 holds the code, the
   model blob and the scan set, read in place; the 512 KiB AXI SRAM at 0x2400_0000 is the
   RAM (.data, .bss with the regressor's scratch, the stack). DTCM (128 KiB at
   0x2000_0000) and SRAM1-4 are left to the application. */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 2M
  RAM   : ORIGIN = 0x24000000, LENGTH = 512K
}
