00001 &
\\
00001 %
\\
00002 &
\\
00002 %
\\
00003 &
\\
00003 %
\\
00010 &
\\
00010 ! Error(1, 0504, "00010 SetProp(Tool.GoToPar.Speed(0.00000))", "Argument out of range")
\\
00010 %
\\
00020 &
\\
00020 %
\\
00030 &
\\
00030 %
\\
00040 &
\\
00040 ! Error(1, 0504, "00040 SetProp(Tool.GoToPar.Speed(-90.00000))", "Argument out of range")
\\
00040 %
\\
00050 &
\\
00050 %
\\
00060 &
\\
00060 %
\\
00070 &
\\
00070 ! Error(1, 0504, "00070 SetProp(Tool.GoToPar.Speed(-1.20000))", "Argument out of range")
\\
00070 %
\\
00080 &
\\
00080 ! Error(1, 0504, "00080 SetProp(Tool.GoToPar.Speed(1234567890123456.00000))", "Argument out of range")
\\
00080 %
\\
00090 &
\\
00090 %
\\
00100 &
\\
00100 %
\\
00110 &
\\
00110 ! Error(1, 0504, "00110 SetProp(Tool.GoToPar.Speed(0.00000))", "Argument out of range")
\\
00110 %
\\
00120 &
\\
00120 %
\\
00130 &
\\
00130 %
\\
00140 &
\\
00140 ! Error(1, 0504, "00140 SetProp(Tool.GoToPar.Speed(-90.00000))", "Argument out of range")
\\
00140 %
\\
00150 &
\\
00150 ! Error(1, 0504, "00150 SetProp(Tool.GoToPar.Speed(0.50000))", "Argument out of range")
\\
00150 %
\\
00160 &
\\
00160 ! Error(1, 0504, "00160 SetProp(Tool.GoToPar.Speed(5000000.00000))", "Argument out of range")
\\
00160 %
\\
00170 &
\\
00170 %
\\
00180 &
\\
00180 %
\\
00190 &
\\
00190 %
\\
00200 &
\\
00200 %
\\
00210 &
\\
00210 ! Error(1, 0504, "00210 SetProp(Tool.GoToPar.Speed(-93.33000))", "Argument out of range")
\\
00210 %
\\
00220 &
\\
00220 ! Error(1, 0504, "00220 SetProp(Tool.GoToPar.Speed(1234.56789))", "Argument out of range")
\\
00220 %
\\
00230 &
\\
00230 ! Error(1, 0504, "00230 SetProp(Tool.GoToPar.Speed(0.00000))", "Argument out of range")
\\
00230 %
\\
00240 &
\\
00240 %
\\
00250 &
\\
00250 ! Error(1, 0504, "00250 SetProp(Tool.GoToPar.Speed(0.63820))", "Argument out of range")
\\
00250 %
\\
00260 &
\\
00260 ! Error(1, 0504, "00260 SetProp(Tool.GoToPar.Speed(-63.33000))", "Argument out of range")
\\
00260 %
\\
00270 &
\\
00270 ! Error(1, 0504, "00270 SetProp(Tool.GoToPar.Speed(-0.00000))", "Argument out of range")
\\
00270 %
\\
00280 &
\\
00280 %
\\
00290 &
\\
00290 %
\\
00300 &
\\
00300 %
\\
00310 &
\\
00310 %
\\
00320 &
\\
00320 ! Error(1, 0504, "00320 SetProp(Tool.GoToPar.Speed(-93.33000))", "Argument out of range")
\\
00320 %
\\
00330 &
\\
00330 ! Error(1, 0504, "00330 SetProp(Tool.GoToPar.Speed(1234.56789))", "Argument out of range")
\\
00330 %
\\
00340 &
\\
00340 ! Error(1, 0504, "00340 SetProp(Tool.GoToPar.Speed(0.00000))", "Argument out of range")
\\
00340 %
\\
00350 &
\\
00350 %
\\
00360 &
\\
00360 ! Error(1, 0504, "00360 SetProp(Tool.GoToPar.Speed(0.63820))", "Argument out of range")
\\
00360 %
\\
00370 &
\\
00370 ! Error(1, 0504, "00370 SetProp(Tool.GoToPar.Speed(-63.33000))", "Argument out of range")
\\
00370 %
\\
00380 &
\\
00380 ! Error(1, 0504, "00380 SetProp(Tool.GoToPar.Speed(-0.00000))", "Argument out of range")
\\
00380 %
\\
00390 &
\\
00390 ! Error(1, 0504, "00390 SetProp(Tool.GoToPar.Speed(0.12300))", "Argument out of range")
\\
00390 %
\\
00400 &
\\
00400 %
\\
09999 &
\\
09999 %
\\
:
: