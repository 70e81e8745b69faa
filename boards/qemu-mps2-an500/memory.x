/* Arm MPS2 with the AN500 FPGA image (Cortex-M7), as QEMU's mps2-an500 maps it:
   ZBT SSRAM1, 4 MiB at 0x0000_0000, holds the image (QEMU loads -kernel there and it
   plays the part of flash: the code, the model blob and the scan set are read in place);
   ZBT SSRAM2/3, 4 MiB at 0x2000_0000, is the RAM (.data, .bss, the stack). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
