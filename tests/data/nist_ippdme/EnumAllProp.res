00001 &
\\
00001 %
\\
00005 &
\\
00005 %
\\
00007 &
\\
00007 %
\\
00010 &
\\
00010 # "GoToPar", "Property"
\\
00010 # "GoToPar.Speed", "Number"
\\
00010 # "GoToPar.Speed", "Property"
\\
00010 # "GoToPar.Speed.Act", "Number"
\\
00010 # "GoToPar.Speed.Def", "Number"
\\
00010 # "GoToPar.Speed.Max", "Number"
\\
00010 # "GoToPar.Speed.Min", "Number"
\\
00010 # "GoToPar.Accel", "Number"
\\
00010 # "GoToPar.Accel", "Property"
\\
00010 # "GoToPar.Accel.Act", "Number"
\\
00010 # "GoToPar.Accel.Def", "Number"
\\
00010 # "GoToPar.Accel.Max", "Number"
\\
00010 # "GoToPar.Accel.Min", "Number"
\\
00010 # "PtMeasPar", "Property"
\\
00010 # "PtMeasPar.Speed", "Number"
\\
00010 # "PtMeasPar.Speed", "Property"
\\
00010 # "PtMeasPar.Speed.Act", "Number"
\\
00010 # "PtMeasPar.Speed.Def", "Number"
\\
00010 # "PtMeasPar.Speed.Max", "Number"
\\
00010 # "PtMeasPar.Speed.Min", "Number"
\\
00010 # "PtMeasPar.Accel", "Number"
\\
00010 # "PtMeasPar.Accel", "Property"
\\
00010 # "PtMeasPar.Accel.Act", "Number"
\\
00010 # "PtMeasPar.Accel.Def", "Number"
\\
00010 # "PtMeasPar.Accel.Max", "Number"
\\
00010 # "PtMeasPar.Accel.Min", "Number"
\\
00010 # "PtMeasPar.Approach", "Number"
\\
00010 # "PtMeasPar.Approach", "Property"
\\
00010 # "PtMeasPar.Approach.Act", "Number"
\\
00010 # "PtMeasPar.Approach.Def", "Number"
\\
00010 # "PtMeasPar.Approach.Max", "Number"
\\
00010 # "PtMeasPar.Approach.Min", "Number"
\\
00010 # "PtMeasPar.Search", "Number"
\\
00010 # "PtMeasPar.Search", "Property"
\\
00010 # "PtMeasPar.Search.Act", "Number"
\\
00010 # "PtMeasPar.Search.Def", "Number"
\\
00010 # "PtMeasPar.Search.Max", "Number"
\\
00010 # "PtMeasPar.Search.Min", "Number"
\\
00010 # "PtMeasPar.Retract", "Number"
\\
00010 # "PtMeasPar.Retract", "Property"
\\
00010 # "PtMeasPar.Retract.Act", "Number"
\\
00010 # "PtMeasPar.Retract.Def", "Number"
\\
00010 # "PtMeasPar.Retract.Max", "Number"
\\
00010 # "PtMeasPar.Retract.Min", "Number"
\\
00010 %
\\
00020 &
\\
00020 # "GoToPar", "Property"
\\
00020 # "GoToPar.Speed", "Number"
\\
00020 # "GoToPar.Speed", "Property"
\\
00020 # "GoToPar.Speed.Act", "Number"
\\
00020 # "GoToPar.Speed.Def", "Number"
\\
00020 # "GoToPar.Speed.Max", "Number"
\\
00020 # "GoToPar.Speed.Min", "Number"
\\
00020 # "GoToPar.Accel", "Number"
\\
00020 # "GoToPar.Accel", "Property"
\\
00020 # "GoToPar.Accel.Act", "Number"
\\
00020 # "GoToPar.Accel.Def", "Number"
\\
00020 # "GoToPar.Accel.Max", "Number"
\\
00020 # "GoToPar.Accel.Min", "Number"
\\
00020 # "PtMeasPar", "Property"
\\
00020 # "PtMeasPar.Speed", "Number"
\\
00020 # "PtMeasPar.Speed", "Property"
\\
00020 # "PtMeasPar.Speed.Act", "Number"
\\
00020 # "PtMeasPar.Speed.Def", "Number"
\\
00020 # "PtMeasPar.Speed.Max", "Number"
\\
00020 # "PtMeasPar.Speed.Min", "Number"
\\
00020 # "PtMeasPar.Accel", "Number"
\\
00020 # "PtMeasPar.Accel", "Property"
\\
00020 # "PtMeasPar.Accel.Act", "Number"
\\
00020 # "PtMeasPar.Accel.Def", "Number"
\\
00020 # "PtMeasPar.Accel.Max", "Number"
\\
00020 # "PtMeasPar.Accel.Min", "Number"
\\
00020 # "PtMeasPar.Approach", "Number"
\\
00020 # "PtMeasPar.Approach", "Property"
\\
00020 # "PtMeasPar.Approach.Act", "Number"
\\
00020 # "PtMeasPar.Approach.Def", "Number"
\\
00020 # "PtMeasPar.Approach.Max", "Number"
\\
00020 # "PtMeasPar.Approach.Min", "Number"
\\
00020 # "PtMeasPar.Search", "Number"
\\
00020 # "PtMeasPar.Search", "Property"
\\
00020 # "PtMeasPar.Search.Act", "Number"
\\
00020 # "PtMeasPar.Search.Def", "Number"
\\
00020 # "PtMeasPar.Search.Max", "Number"
\\
00020 # "PtMeasPar.Search.Min", "Number"
\\
00020 # "PtMeasPar.Retract", "Number"
\\
00020 # "PtMeasPar.Retract", "Property"
\\
00020 # "PtMeasPar.Retract.Act", "Number"
\\
00020 # "PtMeasPar.Retract.Def", "Number"
\\
00020 # "PtMeasPar.Retract.Max", "Number"
\\
00020 # "PtMeasPar.Retract.Min", "Number"
\\
00020 %
\\
00030 &
\\
00030 # "Speed", "Number"
\\
00030 # "Speed", "Property"
\\
00030 # "Speed.Act", "Number"
\\
00030 # "Speed.Def", "Number"
\\
00030 # "Speed.Max", "Number"
\\
00030 # "Speed.Min", "Number"
\\
00030 # "Accel", "Number"
\\
00030 # "Accel", "Property"
\\
00030 # "Accel.Act", "Number"
\\
00030 # "Accel.Def", "Number"
\\
00030 # "Accel.Max", "Number"
\\
00030 # "Accel.Min", "Number"
\\
00030 %
\\
00040 &
\\
00040 # "Speed", "Number"
\\
00040 # "Speed", "Property"
\\
00040 # "Speed.Act", "Number"
\\
00040 # "Speed.Def", "Number"
\\
00040 # "Speed.Max", "Number"
\\
00040 # "Speed.Min", "Number"
\\
00040 # "Accel", "Number"
\\
00040 # "Accel", "Property"
\\
00040 # "Accel.Act", "Number"
\\
00040 # "Accel.Def", "Number"
\\
00040 # "Accel.Max", "Number"
\\
00040 # "Accel.Min", "Number"
\\
00040 # "Approach", "Number"
\\
00040 # "Approach", "Property"
\\
00040 # "Approach.Act", "Number"
\\
00040 # "Approach.Def", "Number"
\\
00040 # "Approach.Max", "Number"
\\
00040 # "Approach.Min", "Number"
\\
00040 # "Search", "Number"
\\
00040 # "Search", "Property"
\\
00040 # "Search.Act", "Number"
\\
00040 # "Search.Def", "Number"
\\
00040 # "Search.Max", "Number"
\\
00040 # "Search.Min", "Number"
\\
00040 # "Retract", "Number"
\\
00040 # "Retract", "Property"
\\
00040 # "Retract.Act", "Number"
\\
00040 # "Retract.Def", "Number"
\\
00040 # "Retract.Max", "Number"
\\
00040 # "Retract.Min", "Number"
\\
00040 %
\\
00050 &
\\
00050 # "Speed", "Number"
\\
00050 # "Speed", "Property"
\\
00050 # "Speed.Act", "Number"
\\
00050 # "Speed.Def", "Number"
\\
00050 # "Speed.Max", "Number"
\\
00050 # "Speed.Min", "Number"
\\
00050 # "Accel", "Number"
\\
00050 # "Accel", "Property"
\\
00050 # "Accel.Act", "Number"
\\
00050 # "Accel.Def", "Number"
\\
00050 # "Accel.Max", "Number"
\\
00050 # "Accel.Min", "Number"
\\
00050 %
\\
00060 &
\\
00060 # "Speed", "Number"
\\
00060 # "Speed", "Property"
\\
00060 # "Speed.Act", "Number"
\\
00060 # "Speed.Def", "Number"
\\
00060 # "Speed.Max", "Number"
\\
00060 # "Speed.Min", "Number"
\\
00060 # "Accel", "Number"
\\
00060 # "Accel", "Property"
\\
00060 # "Accel.Act", "Number"
\\
00060 # "Accel.Def", "Number"
\\
00060 # "Accel.Max", "Number"
\\
00060 # "Accel.Min", "Number"
\\
00060 # "Approach", "Number"
\\
00060 # "Approach", "Property"
\\
00060 # "Approach.Act", "Number"
\\
00060 # "Approach.Def", "Number"
\\
00060 # "Approach.Max", "Number"
\\
00060 # "Approach.Min", "Number"
\\
00060 # "Search", "Number"
\\
00060 # "Search", "Property"
\\
00060 # "Search.Act", "Number"
\\
00060 # "Search.Def", "Number"
\\
00060 # "Search.Max", "Number"
\\
00060 # "Search.Min", "Number"
\\
00060 # "Retract", "Number"
\\
00060 # "Retract", "Property"
\\
00060 # "Retract.Act", "Number"
\\
00060 # "Retract.Def", "Number"
\\
00060 # "Retract.Max", "Number"
\\
00060 # "Retract.Min", "Number"
\\
00060 %
\\
00070 &
\\
00070 # "Act", "Number"
\\
00070 # "Def", "Number"
\\
00070 # "Max", "Number"
\\
00070 # "Min", "Number"
\\
00070 %
\\
00080 &
\\
00080 # "Act", "Number"
\\
00080 # "Def", "Number"
\\
00080 # "Max", "Number"
\\
00080 # "Min", "Number"
\\
00080 %
\\
00090 &
\\
00090 # "Act", "Number"
\\
00090 # "Def", "Number"
\\
00090 # "Max", "Number"
\\
00090 # "Min", "Number"
\\
00090 %
\\
00100 &
\\
00100 # "Act", "Number"
\\
00100 # "Def", "Number"
\\
00100 # "Max", "Number"
\\
00100 # "Min", "Number"
\\
00100 %
\\
00110 &
\\
00110 # "Act", "Number"
\\
00110 # "Def", "Number"
\\
00110 # "Max", "Number"
\\
00110 # "Min", "Number"
\\
00110 %
\\
00120 &
\\
00120 # "Act", "Number"
\\
00120 # "Def", "Number"
\\
00120 # "Max", "Number"
\\
00120 # "Min", "Number"
\\
00120 %
\\
00130 &
\\
00130 # "Act", "Number"
\\
00130 # "Def", "Number"
\\
00130 # "Max", "Number"
\\
00130 # "Min", "Number"
\\
00130 %
\\
00140 &
\\
00140 # "Act", "Number"
\\
00140 # "Def", "Number"
\\
00140 # "Max", "Number"
\\
00140 # "Min", "Number"
\\
00140 %
\\
00150 &
\\
00150 # "Act", "Number"
\\
00150 # "Def", "Number"
\\
00150 # "Max", "Number"
\\
00150 # "Min", "Number"
\\
00150 %
\\
00160 &
\\
00160 # "Act", "Number"
\\
00160 # "Def", "Number"
\\
00160 # "Max", "Number"
\\
00160 # "Min", "Number"
\\
00160 %
\\
00170 &
\\
00170 # "Act", "Number"
\\
00170 # "Def", "Number"
\\
00170 # "Max", "Number"
\\
00170 # "Min", "Number"
\\
00170 %
\\
00180 &
\\
00180 # "Act", "Number"
\\
00180 # "Def", "Number"
\\
00180 # "Max", "Number"
\\
00180 # "Min", "Number"
\\
00180 %
\\
00190 &
\\
00190 # "Act", "Number"
\\
00190 # "Def", "Number"
\\
00190 # "Max", "Number"
\\
00190 # "Min", "Number"
\\
00190 %
\\
00200 &
\\
00200 # "Act", "Number"
\\
00200 # "Def", "Number"
\\
00200 # "Max", "Number"
\\
00200 # "Min", "Number"
\\
00200 %
\\
09999 &
\\
09999 %
\\
:
: